"""The twin's committed recordings: one short tap-and-shear sequence per fingertip, in the lab layout.

``write_twin_recording(root, finger)`` renders, with that finger's ``TwinSensor`` (its variation
fixed by ``seed``), the ``tap_shear_line`` script of ``twin.live`` over one period: no contact,
press to ``depth_mm``, shear along +x to ``shear_mm`` and back, release, no contact (defaults:
120 frames at 60 Hz = 2 s, z = 2 mm, shear 1.5 mm, below slip). ``recordings/<finger>/`` then holds

- ``processed_images/image_0.png``: the no-contact reference (noise-free; not listed in the CSV),
- ``processed_images/image_1.png`` ... ``image_120.png`` and ``targets.csv`` with ``time_s`` and the
  labels ``pose_z, pose_Rx, pose_Ry, shear_x, shear_y`` (mm, deg) and ``fx_n, fy_n, fz_n`` (N, the
  contact model's forces the frame was rendered from),
- ``recording.json``: the finger, the sensor seed, the script and its parameters, how the frames
  were stored.

Storage: frames are rendered at the camera's 1280x720 with the twin's camera noise, then area-
averaged to 240x135 grey (the sensor node's processing size, so the node's resize is the identity)
and written as PNG at compression 9: about 1.5 MB per finger, 7.7 MB for the five. Measured
alternatives: 640x360 with noise 100 KB a frame (60 MB for five), 640x360 noise-free 33 KB (20 MB),
240x135 bilinear with noise 15-17 KB (9-10 MB). Rendering, noise and PNG encoding are deterministic,
so regenerating gives byte-identical files.

Example::

    write_twin_recording("recordings/index", "index")     # or: farm twin-record --out recordings
    rec = read_recording("recordings/index"); rec.reference_image, rec.column("fz_n").max()
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Optional, Union

import cv2
import numpy as np

from microtac_farm import FINGERS
from microtac_farm.common.recordings import write_recording
from microtac_farm.sim.twin.geometry import make_sensor_params
from microtac_farm.sim.twin.live import ScriptedContact
from microtac_farm.sim.twin.sensor import TwinSensor

STORED_SIZE = (240, 135)  # width, height
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 9, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_FILTERED]
LABELS = ("pose_z", "pose_Rx", "pose_Ry", "shear_x", "shear_y", "fx_n", "fy_n", "fz_n")
RECORDING_SCRIPT = ScriptedContact(script="tap_shear_line", period_s=2.0, depth_mm=2.0, shear_mm=1.5)


def store(frame: np.ndarray, size: tuple[int, int] = STORED_SIZE) -> np.ndarray:
    """A rendered frame as stored: area-averaged to ``size`` (what a lower-resolution camera sees)."""
    if (frame.shape[1], frame.shape[0]) == tuple(size):
        return frame
    return cv2.resize(frame, tuple(size), interpolation=cv2.INTER_AREA)


def render_sequence(finger: str, seed: int = 0, script: ScriptedContact = RECORDING_SCRIPT,
                    rate_hz: float = 60.0, n_frames: int = 120,
                    size: tuple[int, int] = STORED_SIZE) -> tuple[np.ndarray, list, list, dict]:
    """(reference, frames, times_s, labels) of one finger's sequence, frames stored at ``size``."""
    sensor = TwinSensor(make_sensor_params(finger, seed))
    reference = store(sensor.reference_frame(), size)
    frames, times = [], []
    labels: dict[str, list[str]] = {k: [] for k in LABELS}
    for i in range(n_frames):
        t = i / rate_hz
        frame, contact = sensor.observe(script.contact_pose(finger, t))
        frames.append(store(frame, size))
        times.append(t)
        p = contact.pose
        for k, v in zip(LABELS, (p.z_mm, p.alpha_deg, p.beta_deg, p.x_mm, p.y_mm,
                                 contact.fx_n, contact.fy_n, contact.fz_n)):
            labels[k].append(f"{v + 0.0:.6f}")  # + 0.0: no "-0.000000"
    return reference, frames, times, labels


def write_twin_recording(root: Union[str, os.PathLike], finger: str, seed: int = 0,
                         script: ScriptedContact = RECORDING_SCRIPT, rate_hz: float = 60.0,
                         n_frames: int = 120, size: tuple[int, int] = STORED_SIZE) -> Path:
    """(Re)write ``root`` as one finger's recording; files the recorder owns are replaced."""
    root = Path(root)
    images = root / "processed_images"
    if images.is_dir():
        for old in images.glob("image_*.png"):
            old.unlink()
    for name in ("targets.csv", "recording.json"):
        if (root / name).exists():
            (root / name).unlink()
    reference, frames, times, labels = render_sequence(finger, seed, script, rate_hz, n_frames, size)
    write_recording(root, frames, times_s=times, labels=labels)
    # the lab layout's writer uses OpenCV's default (fast) PNG level; store at level 9 (15% smaller)
    for i, frame in enumerate(frames):
        cv2.imwrite(str(images / f"image_{i + 1}.png"), frame, PNG_PARAMS)
    cv2.imwrite(str(images / "image_0.png"), reference, PNG_PARAMS)
    meta = {
        "finger": finger,
        "source": "microTac digital twin (simulated), microtac_farm.sim.twin",
        "sensor_seed": seed,
        "script": script.describe(),
        "rate_hz": rate_hz,
        "n_frames": n_frames,
        "duration_s": n_frames / rate_hz,
        "reference": "processed_images/image_0.png (no contact, noise-free; not listed in targets.csv)",
        "rendered_size": [1280, 720],
        "stored_size": list(size),
        "stored_as": ("grey PNG (compression 9, filtered strategy), area-averaged from the 1280x720"
                      " render with camera noise"),
        "labels": {"pose_z": "mm", "pose_Rx": "deg (alpha)", "pose_Ry": "deg (beta)", "shear_x": "mm",
                   "shear_y": "mm", "fx_n": "N", "fy_n": "N", "fz_n": "N"},
        "regenerate": "farm twin-record --out recordings",
    }
    (root / "recording.json").write_text(json.dumps(meta, indent=2) + "\n")
    return root


def write_twin_recordings(out: Union[str, os.PathLike] = "recordings", fingers: Optional[list] = None,
                          seed: int = 0, progress=None, **kwargs) -> dict[str, Path]:
    """One recording per finger under ``out/<finger>/``."""
    fingers = list(fingers or FINGERS)
    it = progress(fingers) if progress else fingers
    return {f: write_twin_recording(Path(out) / f, f, seed=seed, **kwargs) for f in it}


def folder_size_bytes(root: Union[str, os.PathLike]) -> int:
    return sum(p.stat().st_size for p in Path(root).rglob("*") if p.is_file())
