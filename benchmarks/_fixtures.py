"""Synthetic camera-sized recordings for the benchmarks (no rig, no shared data needed)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from microtac_farm.common.recordings import write_recording


def camera_frames(n: int, width: int = 1280, height: int = 720, seed: int = 0) -> list[np.ndarray]:
    """White pins on a dark skin, shifting a little each frame, at the microTac camera's size."""
    rng = np.random.default_rng(seed)
    pins = rng.uniform([200, 40], [width - 200, height - 40], size=(217, 2))
    frames = []
    for i in range(n):
        img = np.full((height, width, 3), 25, np.uint8)
        for x, y in pins + [4 * np.sin(i / 6), 3 * np.cos(i / 9)]:
            cv2.circle(img, (int(x), int(y)), 9, (235, 235, 235), -1, lineType=cv2.LINE_AA)
        frames.append(img)
    return frames


def camera_recording(root: Path, n: int = 60) -> Path:
    frames = camera_frames(n + 1)
    write_recording(root, frames[1:])
    cv2.imwrite(str(root / "processed_images" / "image_0.png"), frames[0])
    return root
