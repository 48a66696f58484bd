"""Tactile datasets in the lab layout, simulated and real alike, for training and evaluation.

One loader (``load_dataset``) reads a folder written by ``farm collect`` or by the Bristol lab's
tools (``processed_images/image_N.png`` + ``targets.csv`` + JSON parameters), applies the image
processing the model needs to the stored images, and keeps images (uint8) and targets (physical
units) in memory. Labels are scaled to [-1, 1] by their ranges; those come from the dataset's own
``collect_params.json`` when it has them (the real TacTip sets) or from a preset.

Presets name the targets of each kind of data:

- ``microtac``: z (mm), alpha, beta (deg), Fx, Fy, Fz (N) - the paper's six outputs;
- ``tactip_real``: z (mm), Rx, Ry (deg), shear x, shear y (mm) - the real TacTip labels.

Example::

    ds = load_dataset("datasets/index/train", preset="microtac")
    ds.images.shape, ds.targets.shape, [s.name for s in ds.labels]
    torch_ds = ds.torch(augment_shift_px=4, seed=0)   # scaled targets, random shifts
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional

import numpy as np

from microtac_farm.common.errors import FrameError
from microtac_farm.common.recordings import image_number, load_frame, read_recording
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.model.labels import MICROTAC_LABELS, LabelSpec, to_unit_range
from microtac_farm.node.processing import process_frame


@dataclass(frozen=True)
class Target:
    """A label: which CSV column, and how the model names it."""

    column: str
    spec: LabelSpec
    collect_key: Optional[tuple[str, int]] = None  # where collect_params.json stores its range


PRESETS: dict[str, tuple[Target, ...]] = {
    "microtac": tuple(Target(c, s) for c, s in zip(
        ("pose_z", "pose_Rx", "pose_Ry", "fx_n", "fy_n", "fz_n"), MICROTAC_LABELS)),
    "tactip_real": (
        Target("pose_z", LabelSpec("z", "mm", 0.0, 6.0), ("pose", 2)),
        Target("pose_Rx", LabelSpec("rx", "deg", -25.0, 25.0), ("pose", 3)),
        Target("pose_Ry", LabelSpec("ry", "deg", -25.0, 25.0), ("pose", 4)),
        Target("shear_x", LabelSpec("shear_x", "mm", -5.0, 5.0), ("shear", 0)),
        Target("shear_y", LabelSpec("shear_y", "mm", -5.0, 5.0), ("shear", 1)),
    ),
}


@dataclass
class TactileDataset:
    """Images (N, H, W) uint8 and targets (N, n) in physical units, with their label specs."""

    root: Path
    images: np.ndarray
    targets: np.ndarray
    labels: tuple[LabelSpec, ...]
    image_params: ProcessingConfig
    names: list[str]
    sensor: str = ""
    # each frame's place in its collection: the CSV's ``time_s`` when it has one, else the N of
    # image_N.png (the lab's tools number frames in the order they take them); None: unknown
    collected: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return len(self.images)

    def scaled_targets(self) -> np.ndarray:
        return to_unit_range(self.targets, self.labels).astype(np.float32)

    def subset(self, indices: Sequence[int]) -> TactileDataset:
        idx = np.asarray(indices)
        return replace(self, images=self.images[idx], targets=self.targets[idx],
                       names=[self.names[i] for i in idx],
                       collected=None if self.collected is None else self.collected[idx])

    def torch(self, augment_shift_px: int = 0, seed: int = 0, augment_noise_std: float = 0.0,
              augment_gamma: float = 0.0):
        from microtac_farm.learning.torch_data import TorchTactileDataset

        return TorchTactileDataset(self.images, self.scaled_targets(), augment_shift_px, seed,
                                   augment_noise_std, augment_gamma)


def concat(datasets: Sequence[TactileDataset]) -> TactileDataset:
    """The aggregate of several sensors' datasets (the labels must agree)."""
    first = datasets[0]
    for ds in datasets[1:]:
        if ds.labels != first.labels or ds.images.shape[1:] != first.images.shape[1:]:
            raise ValueError(f"cannot aggregate {ds.root} with {first.root}: labels or image size differ")
    return replace(first, root=Path("+".join(str(d.root) for d in datasets)),
                   images=np.concatenate([d.images for d in datasets]),
                   targets=np.concatenate([d.targets for d in datasets]),
                   names=[n for d in datasets for n in d.names],
                   sensor="+".join(d.sensor for d in datasets),
                   collected=None if any(d.collected is None for d in datasets)
                   else np.concatenate([d.collected for d in datasets]))


def split(ds: TactileDataset, fraction: float, seed: int) -> tuple[TactileDataset, TactileDataset]:
    """A seeded random split: (the first ``fraction``, the rest)."""
    order = np.random.default_rng(seed).permutation(len(ds))
    cut = int(round(fraction * len(ds)))
    return ds.subset(order[:cut]), ds.subset(order[cut:])


@dataclass
class CollectionSplit:
    """Training frames and two validation sets: ``random`` (frames drawn at random from the same
    stretch of collection as ``train``) and ``late`` (the last frames collected, after every
    training frame), which stands in for a second collection run of the sensor."""

    train: TactileDataset
    random: TactileDataset
    late: TactileDataset
    cut: float  # the collection key (image number or time_s) where ``late`` begins
    one_numbering: bool  # train and val folders numbered as one collection (no shared names)

    def describe(self) -> dict:
        return {"train": len(self.train), "random": len(self.random), "late": len(self.late),
                "late_from": self.cut, "one_numbering": self.one_numbering}


# a collection order this close in rank to a label's values is that label's order: the frames
# were numbered (or taken) sorted by it, so a stretch of the order is a band of the label
ORDER_FOLLOWS_LABEL_RANK_CORRELATION = 0.9
_ORDER_CHECK_MIN_FRAMES = 20  # fewer frames: a rank correlation this high can be chance


class OrderFollowsLabel(ValueError):
    """A dataset's collection order follows one of its labels, so a split by that order would hold
    out a band of the label, not a later stretch of collection that stands in for another run."""


def order_follows_label(ds: TactileDataset) -> Optional[tuple[str, float]]:
    """The label whose values the frames' collection order follows (its name and Spearman rank
    correlation with the order), or None. franka_tactip_1's image numbers follow its depth."""
    from scipy.stats import spearmanr

    if ds.collected is None or len(ds) < _ORDER_CHECK_MIN_FRAMES:
        return None
    order = np.asarray(ds.collected, dtype=float)
    best = None
    for j, spec in enumerate(ds.labels):
        values = ds.targets[:, j]
        if np.ptp(values) == 0 or np.ptp(order) == 0:
            continue
        rho = float(spearmanr(order, values).statistic)
        if abs(rho) >= ORDER_FOLLOWS_LABEL_RANK_CORRELATION and (best is None or abs(rho) > abs(best[1])):
            best = (spec.name, rho)
    return best


def collection_order(ds: TactileDataset, what: str, label_order_ok: bool = False) -> np.ndarray:
    """Each frame's place in its collection, for a split by collection order; a ValueError that
    names ``what`` frames where there is none, ``OrderFollowsLabel`` where it follows a label."""
    if ds.collected is None or len(ds.collected) != len(ds):
        raise ValueError(f"{ds.root}: the {what} frames carry no collection order (no time_s column"
                         " and no image_N numbers), so no split by collection order can be made")
    follows = None if label_order_ok else order_follows_label(ds)
    if follows is not None:
        name, rho = follows
        raise OrderFollowsLabel(
            f"{ds.root}: the {what} frames' order (time_s or image numbers) follows {name} (rank "
            f"correlation {rho:+.2f} over {len(ds)} frames): they are sorted by {name}, not by when "
            f"they were collected, so a split by that order holds out a band of {name} and does not "
            "stand in for another run; validate on val/ alone (--late-fraction 0)")
    return np.asarray(ds.collected, dtype=float)


def collection_split(train: TactileDataset, val: TactileDataset, late_fraction: float = 0.2,
                     label_order_ok: bool = False) -> CollectionSplit:
    """Hold out the last ``late_fraction`` of the training frames in collection order as ``late``.

    When ``train`` and ``val`` share no frame names they are one collection split at random (the
    lab's layout): the validation frames collected at or after the cut join ``late`` and the rest
    form ``random``, so no validation frame shares a stretch of time with the other set. Folders
    numbered separately (each from image_1) keep all of ``val`` as ``random``.

    Raises ``OrderFollowsLabel`` where the order follows a label (``order_follows_label``) unless
    ``label_order_ok``: then ``late`` is a band of that label, an extrapolation test."""
    if not (math.isfinite(late_fraction) and 0 < late_fraction < 1):
        raise ValueError(f"late_fraction must be in (0, 1), got {late_fraction!r}")
    order = collection_order(train, "training", label_order_ok)
    n_late = int(round(late_fraction * len(train)))
    if not 1 <= n_late < len(train):
        raise ValueError(f"{train.root}: {len(train)} training frames leave no late split of "
                         f"{late_fraction:.0%} (it would hold {n_late})")
    rank = np.argsort(order, kind="stable")
    early_idx, late_idx = rank[: len(train) - n_late], rank[len(train) - n_late:]
    cut = float(order[late_idx[0]])
    if float(order[early_idx[-1]]) == cut:
        raise ValueError(f"{train.root}: frames on both sides of the late split share collection key "
                         f"{cut:g}; the collection order cannot separate them")
    one_numbering = not set(train.names) & set(val.names)
    late_parts = [train.subset(late_idx)]
    random = val
    if one_numbering:
        val_order = collection_order(val, "validation", label_order_ok)
        random = val.subset(np.flatnonzero(val_order < cut))
        late_parts.append(val.subset(np.flatnonzero(val_order >= cut)))
        if len(random) == 0:
            raise ValueError(f"{val.root}: every validation frame was collected at or after the late "
                             f"split's start ({cut:g}); none is left for the random split")
    late = concat(late_parts) if len(late_parts) > 1 else late_parts[0]
    late = replace(late, root=train.root, sensor=train.sensor)
    return CollectionSplit(train=train.subset(early_idx), random=random, late=late, cut=cut,
                           one_numbering=one_numbering)


def _ranges_from_collection(root: Path, targets: Sequence[Target]) -> list[LabelSpec]:
    params_path = root / "collect_params.json"
    params = {}
    if params_path.exists():
        try:
            params = json.loads(params_path.read_text())
        except json.JSONDecodeError as exc:
            raise FrameError(f"{params_path}: malformed JSON ({exc})") from exc
    specs = []
    for t in targets:
        spec = t.spec
        if t.collect_key is not None:
            kind, i = t.collect_key
            lo, hi = params.get(f"{kind}_llims"), params.get(f"{kind}_ulims")
            if lo is not None and hi is not None and hi[i] > lo[i]:
                spec = LabelSpec(spec.name, spec.unit, float(lo[i]), float(hi[i]))
        specs.append(spec)
    return specs


def load_dataset(root, preset: str = "microtac", image_params: Optional[ProcessingConfig] = None,
                 limit: Optional[int] = None, progress: bool = False,
                 collection_ranges: bool = True) -> TactileDataset:
    """Read a lab-layout folder into memory, processed to the model's input (default 240x135).

    Label ranges come from the folder's ``collect_params.json`` when it has them and
    ``collection_ranges`` is true; otherwise from the preset (use that to train one model on
    sensors collected over different ranges)."""
    root = Path(root)
    if preset not in PRESETS:
        raise ValueError(f"preset {preset!r} is not one of {sorted(PRESETS)}")
    targets = PRESETS[preset]
    rec = read_recording(root)
    missing = [t.column for t in targets if t.column not in rec.columns]
    if missing:
        raise FrameError(f"{root}: targets.csv lacks the column(s) {missing} that preset '{preset}' needs")
    labels = tuple(_ranges_from_collection(root, targets) if collection_ranges else
                   (t.spec for t in targets))
    params = image_params or ProcessingConfig()
    paths = rec.images[:limit] if limit else rec.images
    iterator = paths
    if progress:
        from tqdm import tqdm

        iterator = tqdm(paths, desc=f"loading {root}", unit="img", leave=False)
    images = np.stack([process_frame(load_frame(p), params) for p in iterator])
    values = np.stack([rec.column(t.column) for t in targets], axis=1)[: len(paths)]
    if rec.times_s is not None:
        collected = np.asarray(rec.times_s[: len(paths)], dtype=float)
    else:
        numbers = [image_number(p.name) for p in paths]
        collected = None if min(numbers) < 0 else np.asarray(numbers, dtype=float)
    sensor = ""
    if (root / "collect_params.json").exists():
        try:
            sensor = str(json.loads((root / "collect_params.json").read_text()).get("sensor", ""))
        except json.JSONDecodeError:
            sensor = ""
    return TactileDataset(root=root, images=images, targets=values, labels=labels,
                          image_params=params, names=[p.name for p in paths],
                          sensor=sensor or root.parent.name, collected=collected)


def blocked_split(train: TactileDataset, val: TactileDataset, fraction: float = 0.2, n_blocks: int = 10,
                  label_order_ok: bool = False) -> CollectionSplit:
    """Hold out whole stretches of collection spread along it: the training frames' collection
    order cut into ``n_blocks`` equal blocks, and every ``round(1 / fraction)``-th block from the
    middle of the first such group held out (``late`` in the result: frames of other stretches of
    time than any training frame). For a sensor whose frames drift along the collection the held
    stretches sample the drift, where the last 20 % alone would sample one end of it.

    Validation frames (one numbering with ``train``) join the held set when they fall in a held
    block's stretch of collection, else the random set; ``cut`` is the first held block's start.
    An order that follows a label is refused as in ``collection_split``."""
    if not (math.isfinite(fraction) and 0 < fraction < 1):
        raise ValueError(f"fraction must be in (0, 1), got {fraction!r}")
    step = int(round(1 / fraction))
    if n_blocks < step:
        raise ValueError(f"n_blocks {n_blocks} must be at least 1 / fraction ({step})")
    order = collection_order(train, "training", label_order_ok)
    rank = np.argsort(order, kind="stable")
    bounds = [int(round(i * len(train) / n_blocks)) for i in range(n_blocks + 1)]
    held = [b for b in range(n_blocks) if b % step == step // 2]
    if any(bounds[b + 1] <= bounds[b] for b in range(n_blocks)):
        raise ValueError(f"{train.root}: {len(train)} training frames are too few for {n_blocks} blocks")
    held_idx = np.concatenate([rank[bounds[b]: bounds[b + 1]] for b in held])
    keep = np.setdiff1d(np.arange(len(train)), held_idx)
    # each held block's stretch of collection keys, from its first frame to the next block's first
    edges = [(order[rank[bounds[b]]], order[rank[bounds[b + 1]]] if bounds[b + 1] < len(train) else np.inf)
             for b in held]
    one_numbering = not set(train.names) & set(val.names)
    parts = [train.subset(held_idx)]
    random = val
    if one_numbering:
        v = collection_order(val, "validation", label_order_ok)
        in_held = np.zeros(len(val), dtype=bool)
        for lo, hi in edges:
            in_held |= (v >= lo) & (v < hi)
        random = val.subset(np.flatnonzero(~in_held))
        parts.append(val.subset(np.flatnonzero(in_held)))
    late = replace(concat(parts) if len(parts) > 1 else parts[0], root=train.root, sensor=train.sensor)
    return CollectionSplit(train=train.subset(keep), random=random, late=late, cut=float(edges[0][0]),
                           one_numbering=one_numbering)
