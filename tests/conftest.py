"""Fixtures shared by the tests (helpers the tests import are in tests/helpers.py)."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

from microtac_farm.common.recordings import write_recording
from tests.helpers import synthetic_frames


@pytest.fixture(scope="session")
def recording(tmp_path_factory) -> Path:
    """A 120-frame lab-layout recording with a reference frame image_0.png."""
    root = tmp_path_factory.mktemp("recording")
    frames = synthetic_frames(121)
    write_recording(root, frames[1:], labels={"pose_z": [i / 100 for i in range(120)]})
    cv2.imwrite(str(root / "processed_images" / "image_0.png"), frames[0])
    return root
