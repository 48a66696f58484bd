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
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional

import numpy as np

from microtac_farm.common.errors import FrameError
from microtac_farm.common.recordings import load_frame, read_recording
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

    def __len__(self) -> int:
        return len(self.images)

    def scaled_targets(self) -> np.ndarray:
        return to_unit_range(self.targets, self.labels).astype(np.float32)

    def subset(self, indices: Sequence[int]) -> TactileDataset:
        idx = np.asarray(indices)
        return replace(self, images=self.images[idx], targets=self.targets[idx],
                       names=[self.names[i] for i in idx])

    def torch(self, augment_shift_px: int = 0, seed: int = 0, augment_noise_std: float = 0.0):
        from microtac_farm.learning.torch_data import TorchTactileDataset

        return TorchTactileDataset(self.images, self.scaled_targets(), augment_shift_px, seed,
                                   augment_noise_std)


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
                   sensor="+".join(d.sensor for d in datasets))


def split(ds: TactileDataset, fraction: float, seed: int) -> tuple[TactileDataset, TactileDataset]:
    """A seeded random split: (the first ``fraction``, the rest)."""
    order = np.random.default_rng(seed).permutation(len(ds))
    cut = int(round(fraction * len(ds)))
    return ds.subset(order[:cut]), ds.subset(order[cut:])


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
    sensor = ""
    if (root / "collect_params.json").exists():
        try:
            sensor = str(json.loads((root / "collect_params.json").read_text()).get("sensor", ""))
        except json.JSONDecodeError:
            sensor = ""
    return TactileDataset(root=root, images=images, targets=values, labels=labels,
                          image_params=params, names=[p.name for p in paths],
                          sensor=sensor or root.parent.name)
