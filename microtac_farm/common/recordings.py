"""Recorded tactile frames in the lab's layout, shared by replay sources and dataset loaders.

A recording is a folder holding ``processed_images/image_N.png`` and a CSV with one row per image:
``targets.csv`` (the Bristol lab's layout, column ``sensor_image`` plus label columns) or
``frames.csv``. An optional ``time_s`` column carries capture times for replay at the recorded rate;
without it, frames are ordered by their number N (the order they were collected in). Parameters
such as ``processed_image_params.json`` are read when present.

Example::

    rec = read_recording("../shared/data/tactip_real/cr_tactip/train")
    len(rec), rec.images[0].name, rec.column("pose_z")[:3]
    image = load_frame(rec.images[0])
"""

from __future__ import annotations

import csv
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

import cv2
import numpy as np

from microtac_farm.common.errors import CorruptFrameError, FrameError

CSV_NAMES = ("targets.csv", "frames.csv")
_NUMBER = re.compile(r"(\d+)")


@dataclass
class Recording:
    root: Path
    images: list[Path]
    columns: dict[str, list[str]]
    times_s: Optional[np.ndarray] = None
    params: dict = field(default_factory=dict)  # the JSON files beside the CSV, by stem

    def __len__(self) -> int:
        return len(self.images)

    def column(self, name: str) -> np.ndarray:
        if name not in self.columns:
            raise KeyError(f"recording {self.root} has no column '{name}'; it has {sorted(self.columns)}")
        try:
            return np.asarray(self.columns[name], dtype=float)
        except ValueError as exc:
            raise FrameError(f"recording {self.root}: column '{name}' is not numeric ({exc})") from exc

    @property
    def reference_image(self) -> Optional[Path]:
        """``processed_images/image_0.png`` when it exists and is not a listed sample (lab convention)."""
        candidate = self.root / "processed_images" / "image_0.png"
        if candidate.exists() and candidate not in set(self.images):
            return candidate
        return None


def _image_number(name: str) -> int:
    match = _NUMBER.findall(name)
    return int(match[-1]) if match else -1


def read_recording(root: Union[str, os.PathLike], check_files: bool = True) -> Recording:
    """Read a recording's index (not its images). Errors name the folder and what is missing."""
    root = Path(root)
    if not root.is_dir():
        raise FrameError(f"recording folder {root} does not exist")
    image_dir = root / "processed_images"
    if not image_dir.is_dir():
        raise FrameError(f"recording {root} has no processed_images/ folder")
    csv_path = next((root / n for n in CSV_NAMES if (root / n).exists()), None)
    if csv_path is None:
        raise FrameError(f"recording {root} has neither of {list(CSV_NAMES)}")
    with open(csv_path, newline="") as fh:
        reader = csv.DictReader(fh)
        header = reader.fieldnames or []
        image_col = "sensor_image" if "sensor_image" in header else "image" if "image" in header else None
        if image_col is None:
            raise FrameError(f"{csv_path}: no 'sensor_image' (or 'image') column; header is {header}")
        rows = list(reader)
    if not rows:
        raise FrameError(f"{csv_path}: lists no frames")
    has_time = "time_s" in header
    if has_time:
        rows.sort(key=lambda r: float(r["time_s"]))
    else:
        rows.sort(key=lambda r: _image_number(r[image_col]))
    images = [image_dir / r[image_col] for r in rows]
    if check_files:
        missing = [p for p in images if not p.exists()]
        if missing:
            raise FrameError(f"{csv_path}: {len(missing)} listed image(s) missing, first {missing[0]}")
    columns = {name: [r[name] for r in rows] for name in header if name != image_col}
    times = np.asarray(columns["time_s"], dtype=float) if has_time else None
    params = {}
    for path in sorted(root.glob("*.json")):
        try:
            params[path.stem] = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            # a malformed side file must not stop a replay; the loaders that need it say so
            params[path.stem] = {"_error": f"{path}: {exc}"}
    return Recording(root=root, images=images, columns=columns, times_s=times, params=params)


def load_frame(path: Union[str, os.PathLike]) -> np.ndarray:
    """Decode one image file (grey stays grey, colour is BGR); ``CorruptFrameError`` names the file."""
    path = str(path)
    if not os.path.exists(path):
        raise CorruptFrameError(f"frame {path} does not exist")
    data = np.fromfile(path, dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise CorruptFrameError(f"corrupt frame {path}: OpenCV could not decode it ({data.size} bytes)")
    if image.dtype != np.uint8:
        if image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
        else:
            raise CorruptFrameError(f"frame {path}: unsupported pixel type {image.dtype}")
    return image


def write_recording(root: Union[str, os.PathLike], frames: list[np.ndarray],
                    times_s: Optional[list[float]] = None, labels: Optional[dict] = None,
                    csv_name: str = "targets.csv") -> Path:
    """Write frames in the lab layout (used by tests and the twin's recorder)."""
    root = Path(root)
    (root / "processed_images").mkdir(parents=True, exist_ok=True)
    labels = labels or {}
    header = ["sensor_image"] + (["time_s"] if times_s is not None else []) + list(labels)
    with open(root / csv_name, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        for i, frame in enumerate(frames):
            name = f"image_{i + 1}.png"
            if not cv2.imwrite(str(root / "processed_images" / name), frame):
                raise FrameError(f"could not write {root / 'processed_images' / name}")
            row = [name] + ([f"{times_s[i]:.6f}"] if times_s is not None else [])
            row += [labels[k][i] for k in labels]
            writer.writerow(row)
    return root
