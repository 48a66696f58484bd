"""Writes a collection in the lab's layout, one sample at a time, so that it can be resumed.

A collection folder holds ``processed_images/image_N.png`` (240x135 grey, ``process_frame`` with
the default ``ProcessingConfig``; ``image_0.png`` is the no-contact reference), ``targets.csv``
(one row per image, ``COLUMNS``), ``processed_image_params.json`` and ``collect_params.json``.

Each sample's image is written first (to a temporary name, then renamed), then its row is appended
and flushed, so killing the process loses at most the sample in progress. Opening an existing
folder drops a trailing partial row and any image without a row, and continues at the next index;
a folder whose ``collect_params.json`` differs (sensor, seed, ranges, streams, filters) is refused.

Example::

    from microtac_farm.sim.collection.datasets import collection_params
    from microtac_farm.sim.collection.protocol import collect_sample, draw_pose
    from microtac_farm.sim.collection.simulated import make_simulated_rig

    rig = make_simulated_rig("index", seed=1)
    params = collection_params("index", 1, 3, rig.description)
    with CollectionWriter("/tmp/c", params) as w:
        w.next_index                                     # 1 when new, m + 1 after m rows
        w.append(collect_sample(rig, w.next_index, draw_pose(1, w.next_index)))
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import re
from pathlib import Path
from typing import Optional, Union

import cv2
import numpy as np

from microtac_farm.common.errors import ConfigError
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.processing.pipeline import process_frame
from microtac_farm.sim.collection.interfaces import CollectionError
from microtac_farm.sim.collection.protocol import Sample

log = logging.getLogger(__name__)

COLUMNS = ("sensor_image", "pose_z", "pose_Rx", "pose_Ry", "shear_x", "shear_y", "fx_n", "fy_n", "fz_n",
           "true_fx_n", "true_fy_n", "true_fz_n", "slipped")
PARAMS_FILE = "collect_params.json"
CSV_FILE = "targets.csv"
# keys of collect_params.json that may change between a run and its resumption
NOT_COMPARED = ("n", "software_version")
DEFAULT_PROCESSING = ProcessingConfig()  # the node's default pipeline: grey, bilinear to 240x135
_IMAGE = re.compile(r"^image_(\d+)\.png$")


class ResumeMismatchError(CollectionError, ConfigError):
    """An existing collection folder was made with different settings."""


def sample_row(sample: Sample) -> list[str]:
    """The CSV row of a sample (pure)."""
    p = sample.pose
    values = [p.z_mm, p.alpha_deg, p.beta_deg, p.x_mm, p.y_mm, *sample.forces_n]
    truth = [""] * 3 if sample.true_forces_n is None else [f"{v:.6f}" for v in sample.true_forces_n]
    slipped = "" if sample.slipped is None else str(int(bool(sample.slipped)))
    return [f"image_{sample.index}.png", *(f"{v:.6f}" for v in values), *truth, slipped]


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def params_diff(old: dict, new: dict, ignore: tuple[str, ...] = NOT_COMPARED) -> list[str]:
    """Dotted keys whose values differ between two parameter dicts (pure).

    >>> params_diff({"seed": 1, "ranges": {"z": [0, 4]}}, {"seed": 2, "ranges": {"z": [0, 4]}})
    ['seed']
    """
    a, b = _flatten(json.loads(json.dumps(old))), _flatten(json.loads(json.dumps(new)))
    return sorted(k for k in set(a) | set(b) if k not in ignore and a.get(k) != b.get(k))


def check_resumable(out: Path, params: dict) -> Optional[dict]:
    """The folder's recorded parameters, after checking that ``params`` may resume it (None: new).

    Raises ``ResumeMismatchError`` naming the folder and the differing keys.
    """
    params_path = out / PARAMS_FILE
    if not params_path.exists():
        if out.exists() and any(out.iterdir()):
            raise CollectionError(f"{out} is not empty and has no {PARAMS_FILE}: not a collection "
                                  "folder; choose an empty or new --out folder")
        return None
    try:
        old = json.loads(params_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CollectionError(f"{params_path} is unreadable ({exc}); use a new --out folder") from exc
    diff = params_diff(old, params)
    if diff:
        before, now = _flatten(old), _flatten(json.loads(json.dumps(params)))
        shown = ", ".join(f"{k} ({before.get(k)!r} there, {now.get(k)!r} now)" for k in diff[:6])
        more = f" and {len(diff) - 6} more" if len(diff) > 6 else ""
        raise ResumeMismatchError(f"refusing to resume into {out}: its {PARAMS_FILE} differs in {shown}"
                                  f"{more}; use a new --out folder or the folder's settings")
    return old


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def write_json(path: Path, obj: dict) -> None:
    _write_atomic(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def repair(out: Path) -> int:
    """Make ``out`` consistent after an interruption; returns the number of complete rows m.

    Drops a trailing partial row of ``targets.csv``, removes temporary files and any image
    ``image_k.png`` with k > m (written before its row was). Rows must be images 1..m in order.
    """
    csv_path, images = out / CSV_FILE, out / "processed_images"
    rows, data = 0, b""
    if csv_path.exists():
        data = csv_path.read_bytes()
        if b"\n" not in data:  # killed while writing the header
            csv_path.unlink()
            data = b""
    if data:
        lines = data.split(b"\n")
        if lines[0].decode(errors="replace").strip() != ",".join(COLUMNS):
            raise CollectionError(f"{csv_path}: header is not this collector's ({','.join(COLUMNS)}); "
                                  "use a new --out folder")
        keep = len(lines[0]) + 1
        for number, line in enumerate(lines[1:-1], start=1):  # lines[-1] lacks its newline: partial
            fields = line.decode(errors="replace").split(",")
            if len(fields) != len(COLUMNS) or fields[0] != f"image_{number}.png":
                raise CollectionError(f"{csv_path}: line {number + 1} is not row {number} "
                                      f"({line[:60]!r}); the file was edited, start a new --out folder")
            if not (images / fields[0]).exists():
                raise CollectionError(f"{csv_path}: row {number} lists {images / fields[0]}, which is "
                                      "missing; restore it or start a new --out folder")
            keep += len(line) + 1
            rows = number
        if keep < len(data):
            log.warning("%s: dropping a partial last row (%d bytes)", csv_path, len(data) - keep)
            with open(csv_path, "r+b") as fh:
                fh.truncate(keep)
    if images.is_dir():
        for path in images.iterdir():
            match = _IMAGE.match(path.name)
            if path.name.endswith(".tmp") or (match and int(match.group(1)) > rows):
                log.warning("%s: removing %s (no row)", out, path.name)
                path.unlink()
    return rows


class CollectionWriter:
    """Appends samples to a collection folder, creating it or resuming it (see the module docs)."""

    def __init__(self, out: Union[str, os.PathLike], params: dict,
                 processing: ProcessingConfig = DEFAULT_PROCESSING):
        self.out, self.processing = Path(out), processing
        self.params = json.loads(json.dumps(params))
        params_path = self.out / PARAMS_FILE
        old = check_resumable(self.out, self.params)
        if old is not None and old.get("software_version") != self.params.get("software_version"):
            log.warning("%s was started by version %s, resumed by %s", self.out,
                        old.get("software_version"), self.params.get("software_version"))
        (self.out / "processed_images").mkdir(parents=True, exist_ok=True)
        rows = repair(self.out)
        write_json(params_path, self.params)
        write_json(self.out / "processed_image_params.json", dataclasses.asdict(processing))
        self.next_index = rows + 1
        csv_path = self.out / CSV_FILE
        new = not csv_path.exists()
        self._fh = open(csv_path, "a", newline="")
        if new:
            self._fh.write(",".join(COLUMNS) + "\n")
            self._fh.flush()

    @property
    def has_reference(self) -> bool:
        return (self.out / "processed_images" / "image_0.png").exists()

    def _write_image(self, name: str, frame: np.ndarray) -> None:
        small = process_frame(frame, self.processing)
        ok, buf = cv2.imencode(".png", small)
        if not ok:
            raise CollectionError(f"could not encode {self.out / 'processed_images' / name}")
        _write_atomic(self.out / "processed_images" / name, buf.tobytes())

    def write_reference(self, frame: np.ndarray) -> None:
        """Write the no-contact frame as ``image_0.png``."""
        self._write_image("image_0.png", frame)

    def append(self, sample: Sample) -> None:
        """Write the sample's image, then its row (flushed); indices must follow on."""
        if sample.index != self.next_index:
            raise CollectionError(f"{self.out}: sample {sample.index} given where {self.next_index} is due")
        self._write_image(f"image_{sample.index}.png", sample.image)
        self._fh.write(",".join(sample_row(sample)) + "\n")
        self._fh.flush()
        self.next_index += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> CollectionWriter:
        return self

    def __exit__(self, *exc) -> Optional[bool]:
        self.close()
        return None
