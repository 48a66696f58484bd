"""Helpers the tests import: paths, the real TacTip data's location, synthetic frames, sensor configs.

The real TacTip data is read from ``$MICROTAC_TACTIP_REAL``, by default ``../shared/data/tactip_real``
beside the repository; tests that need it skip, naming the variable, when it is not there.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
TACTIP_REAL_ENV = "MICROTAC_TACTIP_REAL"
TACTIP_REAL = Path(os.environ.get(TACTIP_REAL_ENV) or REPO.parent / "shared" / "data" / "tactip_real")
CR_TRAIN = TACTIP_REAL / "cr_tactip" / "train"
REAL_DATA_SKIP_REASON = f"real TacTip data not at {TACTIP_REAL} (set {TACTIP_REAL_ENV} to its folder)"


def needs_real_data():
    return pytest.mark.skipif(not CR_TRAIN.is_dir(), reason=REAL_DATA_SKIP_REASON)


def synthetic_frames(n: int, width: int = 320, height: int = 180, seed: int = 0) -> list[np.ndarray]:
    """Dots on a dark skin that drift with the frame number (a stand-in for marker frames)."""
    rng = np.random.default_rng(seed)
    pins = rng.uniform([10, 10], [width - 10, height - 10], size=(60, 2))
    frames = []
    for i in range(n):
        img = np.full((height, width, 3), 30, np.uint8)
        for x, y in pins + [3 * np.sin(i / 5), 2 * np.cos(i / 7)]:
            cv2.circle(img, (int(x), int(y)), 3, (230, 230, 230), -1)
        frames.append(img)
    return frames


def write_sensor_config(path: Path, finger: str, recording: Path, port: int, ns_port: int,
                        **extra) -> Path:
    raw = {
        "finger": finger,
        "source": {"type": "replay", "path": str(recording), "rate_hz": 60.0, "loop": True},
        "processing": {"size": [240, 135]},
        "reference": str(recording / "processed_images" / "image_0.png"),
        "model": None,
        "node": {"host": "127.0.0.1", "port": port,
                 "name_server": {"host": "127.0.0.1", "port": ns_port}, "register_retry_s": 0.2},
    }
    for key, value in extra.items():
        raw[key] = value if not isinstance(value, dict) else {**(raw.get(key) or {}), **value}
    path.write_text(yaml.safe_dump(raw))
    return path


def wait_until(predicate, timeout_s: float, step_s: float = 0.005) -> bool:
    """Poll ``predicate`` until it holds or ``timeout_s`` passes; its last answer."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return predicate()


def apt_install(package: str) -> None:
    """Install a Debian package the test needs (a browser, a compose binary) with apt-get, as root;
    the test skips, naming the package, where it cannot (not root, no apt-get, no registry)."""
    import shutil
    import subprocess

    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        pytest.skip(f"{package} is not installed, and apt-get cannot install it here (not root or no"
                    f" apt-get): apt-get install {package}")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    install = ["apt-get", "install", "-y", "-qq", "--no-install-recommends", package]
    if subprocess.run(install, env=env, capture_output=True, timeout=600).returncode != 0:
        subprocess.run(["apt-get", "update", "-qq"], env=env, capture_output=True, timeout=600)
        done = subprocess.run(install, env=env, capture_output=True, text=True, timeout=600)
        if done.returncode != 0:
            pytest.skip(f"apt-get could not install {package}: {done.stderr.strip()[-300:]}")
