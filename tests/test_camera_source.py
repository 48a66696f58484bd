"""CameraSource without a camera: real OpenCV captures of video files written here, and fakes
(via ``capture_factory``) for drops, hangs and frozen drivers."""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import pytest

from microtac_farm.common.errors import CameraError, StaleFrameError
from microtac_farm.node.config import CameraSourceConfig
from microtac_farm.node.sources import camera as camera_mod
from microtac_farm.node.sources.camera import CameraSource, resolve_device

W, H = 320, 240


def write_video(path: Path, n: int = 30, identical: bool = False) -> Path:
    """An MJPG .avi of ``n`` frames of W x H; each frame differs everywhere unless ``identical``."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (W, H))
    assert writer.isOpened(), "this OpenCV build cannot write MJPG .avi files"
    ramp = np.add.outer(np.arange(H), np.arange(W)) % 64
    for i in range(n):
        level = 0 if identical else (i * 37) % 160
        image = np.stack([ramp + level, ramp * 2 + level // 2, np.full((H, W), level)], axis=-1)
        writer.write(image.astype(np.uint8))
    writer.release()
    return path


@pytest.fixture
def video(tmp_path: Path) -> Path:
    return write_video(tmp_path / "pattern.avi")


def wait_for(cond: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


class FakeDevice:
    """A camera the test controls. ``down`` makes reads and opens fail; ``hang`` blocks read()."""

    def __init__(self, identical: bool = False, fail_after: int | None = None,
                 rate_hz: float = 200):
        self.identical, self.fail_after, self.period_s = identical, fail_after, 1.0 / rate_hz
        self.down = threading.Event()
        self.hang: threading.Event | None = None  # read() waits on it while set here
        self.count = 0
        self.opened: list[tuple[object, int]] = []
        self.sets: list[tuple[int, float]] = []

    def factory(self, device: object, api: int) -> FakeCapture:
        self.opened.append((device, api))
        return FakeCapture(self)


class FakeCapture:
    def __init__(self, dev: FakeDevice):
        self.dev = dev

    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return not self.dev.down.is_set()

    def read(self) -> tuple[bool, np.ndarray | None]:
        dev = self.dev
        time.sleep(dev.period_s)
        if dev.hang is not None:
            dev.hang.wait()
        if dev.down.is_set():
            return False, None
        dev.count += 1
        if dev.fail_after is not None and dev.count == dev.fail_after:
            dev.down.set()
        return True, np.full((24, 32, 3), 7 if dev.identical else dev.count % 256, np.uint8)

    def set(self, prop: int, value: float) -> bool:
        self.dev.sets.append((prop, value))
        return True

    def get(self, prop: int) -> float:
        return {cv2.CAP_PROP_FRAME_WIDTH: 32, cv2.CAP_PROP_FRAME_HEIGHT: 24}.get(prop, 0.0)

    def release(self) -> None:
        pass


# -- real OpenCV captures ---------------------------------------------------------------------

def test_video_file_frames_arrive_in_order(video: Path):
    with CameraSource("index", str(video)) as cam:
        frames = [cam.next_frame(timeout_s=5)]
        for _ in range(20):
            frames.append(cam.next_frame(after_index=frames[-1].index, timeout_s=5))
        health = cam.health()
    assert all(f.image.shape == (H, W, 3) for f in frames)
    assert all(b.index > a.index for a, b in zip(frames, frames[1:]))
    assert all(b.capture_time_s >= a.capture_time_s for a, b in zip(frames, frames[1:]))
    assert frames[-1].capture_time_s <= time.monotonic()
    assert (health["width"], health["height"]) == (W, H)
    assert health["type"] == "CameraSource" and health["frozen"] is False


def test_video_file_end_is_a_drop_and_the_source_reconnects(tmp_path: Path):
    path = write_video(tmp_path / "short.avi", n=10)
    with CameraSource("index", str(path), reconnect_backoff_s=(0.01, 0.05)) as cam:
        index = -1
        while index < 35:  # more than three times the frames the file holds
            index = cam.next_frame(after_index=index, timeout_s=5).index
        assert cam.reconnects >= 1
        assert cam.health()["reconnects"] == cam.reconnects


def test_changing_stream_is_never_frozen(video: Path):
    with CameraSource("index", str(video), frozen_after_s=0.05) as cam:
        index, seen = -1, []
        for _ in range(60):
            index = cam.next_frame(after_index=index, timeout_s=5).index
            seen.append(cam.health()["frozen"])
            assert "frozen" not in cam.problem()
        assert not any(seen)
        assert cam.frozen_for_s() == 0.0


@pytest.mark.parametrize("device", ["/dev/v4l/by-id/usb-Nobody-video-index0", "missing.avi"])
def test_cannot_open_names_the_device(tmp_path: Path, device: str):
    if not device.startswith("/"):
        device = str(tmp_path / device)
    cam = CameraSource("index", device)
    with pytest.raises(CameraError, match="could not be opened") as info:
        cam.start()
    assert device in str(info.value) and "'index'" in str(info.value)
    assert not cam.running


def test_symlinked_device_resolves_and_opens(tmp_path: Path, video: Path):
    link = tmp_path / "usb-Cam-video-index0"
    link.symlink_to(video)
    assert resolve_device(str(link)) == (os.path.realpath(video), cv2.CAP_ANY)
    with CameraSource("index", str(link)) as cam:
        assert cam.next_frame(timeout_s=5).image.shape == (H, W, 3)
        assert cam.health()["resolved_device"] == os.path.realpath(video)


# -- resolve_device ---------------------------------------------------------------------------

def test_resolve_device_choices(monkeypatch: pytest.MonkeyPatch):
    assert resolve_device(2) == (2, cv2.CAP_ANY)
    assert resolve_device(" 3 ") == (3, cv2.CAP_ANY)
    assert resolve_device("rtsp://cam.local/stream") == ("rtsp://cam.local/stream", cv2.CAP_ANY)
    assert resolve_device("/dev/video0") == ("/dev/video0", cv2.CAP_V4L2)
    by_id = "/dev/v4l/by-id/usb-Cam-video-index0"
    monkeypatch.setattr(camera_mod.os.path, "realpath",
                        lambda p: "/dev/video2" if p == by_id else p)
    assert resolve_device(by_id) == ("/dev/video2", cv2.CAP_V4L2)
    with pytest.raises(TypeError):
        resolve_device(True)


def test_by_id_device_is_opened_by_its_real_path_with_v4l2(monkeypatch: pytest.MonkeyPatch):
    by_id = "/dev/v4l/by-id/usb-Cam-video-index0"
    monkeypatch.setattr(camera_mod.os.path, "realpath",
                        lambda p: "/dev/video2" if p == by_id else p)
    dev = FakeDevice()
    dev.down.set()
    cam = CameraSource("index", by_id, capture_factory=dev.factory)
    with pytest.raises(CameraError) as info:
        cam.start()
    assert dev.opened == [("/dev/video2", cv2.CAP_V4L2)]
    assert f"{by_id} -> /dev/video2" in str(info.value)
    assert "another process" in str(info.value)


def test_device_gets_mjpg_and_size_and_a_warning_when_the_size_differs(
        caplog: pytest.LogCaptureFixture):
    dev = FakeDevice()
    with caplog.at_level(logging.WARNING, logger=camera_mod.__name__):
        with CameraSource("index", 0, fps=30, capture_factory=dev.factory) as cam:
            cam.next_frame(timeout_s=5)
    props = dict(dev.sets)
    assert props[cv2.CAP_PROP_FOURCC] == cv2.VideoWriter_fourcc(*"MJPG")
    assert (props[cv2.CAP_PROP_FRAME_WIDTH], props[cv2.CAP_PROP_FRAME_HEIGHT]) == (1280, 720)
    assert props[cv2.CAP_PROP_FPS] == 30
    assert [p for p, _ in dev.sets].index(cv2.CAP_PROP_FOURCC) == 0  # before the size
    assert any("32x24" in r.getMessage() and "1280x720" in r.getMessage() for r in caplog.records)


def test_from_config():
    cfg = CameraSourceConfig(device="/dev/video4", width=640, height=480, fps=60.0,
                             stale_after_s=0.3, frozen_after_s=2.0)
    cam = CameraSource.from_config("thumb", cfg)
    assert (cam.name, cam.device, cam.width, cam.height, cam.fps) == (
        "thumb", "/dev/video4", 640, 480, 60.0)
    assert (cam.stale_after_s, cam.frozen_after_s) == (0.3, 2.0)


# -- fakes: drops, hangs, frozen drivers ----------------------------------------------------------

def test_outage_is_reported_while_down_and_cleared_after():
    dev = FakeDevice(fail_after=5)
    with CameraSource("index", 0, capture_factory=dev.factory,
                      reconnect_backoff_s=(0.01, 0.05)) as cam:
        assert wait_for(lambda: "disconnected" in cam.problem())
        assert wait_for(lambda: "attempt 3" in cam.problem() or "attempt 4" in cam.problem())
        assert "reconnecting" in cam.problem()
        health = cam.health()
        assert health["connected"] is False and health["reconnects"] == 0
        assert "camera dropped" in (cam.last_error or "")
        before = cam.health()["latest_index"]
        dev.down.clear()
        frame = cam.next_frame(after_index=before, timeout_s=5)
        assert frame.index > before
        assert wait_for(lambda: cam.problem() == "")
        assert cam.reconnects == 1 and cam.health()["connected"] is True
        assert len(dev.opened) > 2  # the first open plus the failed and the good reopens


def test_close_returns_promptly_while_reconnecting():
    dev = FakeDevice(fail_after=2)
    cam = CameraSource("index", 0, capture_factory=dev.factory, reconnect_backoff_s=(5.0, 10.0))
    cam.start()
    assert wait_for(lambda: "disconnected" in cam.problem())
    cam.close(timeout_s=3)
    assert not cam._thread.is_alive()  # it was waiting 5 s for its first reconnect


def test_hung_read_is_reported():
    dev = FakeDevice()
    with CameraSource("index", 0, capture_factory=dev.factory, stale_after_s=0.1) as cam:
        cam.next_frame(timeout_s=5)
        dev.hang = threading.Event()
        try:
            assert wait_for(lambda: "no frame for" in cam.problem())
            with pytest.raises(StaleFrameError, match="no frame for"):
                cam.latest(max_age_s=0.1)
        finally:
            dev.hang.set()


def test_identical_frames_are_frozen_but_still_published():
    dev = FakeDevice(identical=True)
    with CameraSource("index", 0, capture_factory=dev.factory, frozen_after_s=0.2) as cam:
        assert wait_for(lambda: cam.health()["frozen"])
        assert "camera frozen: identical frames for" in cam.problem()
        with pytest.raises(StaleFrameError, match="frozen"):
            cam.latest(max_age_s=10.0)
        index = cam.health()["latest_index"]
        assert cam.next_frame(after_index=index, timeout_s=5).index > index
        dev.identical = False  # the driver recovers: frames change again
        assert wait_for(lambda: not cam.health()["frozen"])
        assert cam.latest(max_age_s=10.0).index > index and cam.problem() == ""
