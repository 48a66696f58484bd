"""A live camera (USB/V4L2 device, or anything ``cv2.VideoCapture`` opens) as a ``FrameSource``.

The reader thread keeps reading, so the newest frame is always ready. A dropped camera (``read()``
fails) is released and reopened with exponential backoff until it works or the source is closed;
a frozen camera (identical frames) and a hung one (``read()`` blocks) are reported by ``problem()``
and make ``latest()`` raise ``StaleFrameError``.

Example::

    with CameraSource("index", "/dev/v4l/by-id/usb-Cam-video-index0") as cam:
        frame = cam.latest(max_age_s=0.1)   # StaleFrameError if old, frozen or disconnected
        cam.health()                        # {..., 'reconnects': 0, 'frozen': False, ...}
"""

from __future__ import annotations

import logging
import os
import time
from typing import Any, Callable, Protocol, Union

import cv2
import numpy as np

from microtac_farm.common.errors import CameraError, ConfigError, SourceClosedError, StaleFrameError
from microtac_farm.node.sources.base import Frame, FrameSource

log = logging.getLogger(__name__)

Device = Union[int, str]


class Capture(Protocol):
    """What the source needs of a capture: the subset of ``cv2.VideoCapture`` it calls."""

    def read(self) -> tuple[bool, np.ndarray | None]: ...
    def isOpened(self) -> bool: ...  # OpenCV's spelling
    def release(self) -> None: ...
    def set(self, prop: int, value: float) -> bool: ...
    def get(self, prop: int) -> float: ...


def resolve_device(device: Device) -> tuple[Device, int]:
    """Choose what to open and with which OpenCV backend: ``(index or path, cv2.CAP_*)``.

    An int (or a string of digits) is a camera index. A ``/dev/...`` path is resolved through its
    symlinks (``/dev/v4l/by-id/...`` -> ``/dev/video2``) and opened with V4L2; another symlink is
    resolved too. Anything else (video file, URL, GStreamer pipeline) is opened as given.

    >>> resolve_device(0) == (0, cv2.CAP_ANY)
    True
    """
    if isinstance(device, bool) or not isinstance(device, (int, str)):
        raise TypeError(f"camera device must be an index or a path, got {device!r}")
    if isinstance(device, int):
        return device, cv2.CAP_ANY
    text = device.strip()
    if text.isdigit():
        return int(text), cv2.CAP_ANY
    if text.startswith("/dev/") or os.path.islink(text):
        real = os.path.realpath(text)
        return real, cv2.CAP_V4L2 if real.startswith("/dev/") else cv2.CAP_ANY
    return text, cv2.CAP_ANY


class CameraSource(FrameSource):
    """Frames from ``cv2.VideoCapture(device)``; see the module docstring."""

    def __init__(self, name: str, device: Device, width: int = 1280, height: int = 720,
                 fps: float | None = None, stale_after_s: float = 0.5,
                 frozen_after_s: float = 1.0,
                 reconnect_backoff_s: tuple[float, float] = (0.05, 2.0),
                 capture_factory: Callable[[Device, int], Capture] | None = None):
        super().__init__(name)
        first, most = reconnect_backoff_s
        if not 0 < first <= most:
            raise ValueError(f"camera '{name}': reconnect_backoff_s {reconnect_backoff_s!r} must be"
                             " (first, max) with 0 < first <= max")
        if min(width, height) <= 0 or stale_after_s <= 0 or frozen_after_s <= 0:
            raise ValueError(f"camera '{name}': width, height, stale_after_s and frozen_after_s"
                             " must be positive")
        self.device = device
        self.width, self.height, self.fps = width, height, fps
        self.stale_after_s, self.frozen_after_s = stale_after_s, frozen_after_s
        self.reconnect_backoff_s = (first, most)
        self._factory = capture_factory or cv2.VideoCapture
        self._cap: Capture | None = None
        self._resolved: Device = device
        self._obtained: tuple[int, int, float] | None = None  # width, height, fps
        self.reconnects = 0
        self._opened_t: float | None = None
        self._grab_t: float | None = None  # time.monotonic() right after the last good read()
        self._down_since: float | None = None
        self._attempt = 0
        self._delay = first
        self._last_sig: bytes | None = None
        self._same_since: float | None = None  # capture time of the first of identical frames

    @classmethod
    def from_config(cls, name: str, cfg: Any) -> CameraSource:
        """Build from a ``CameraSourceConfig``."""
        if cfg.type != "camera" or cfg.device is None:
            raise ConfigError(f"camera '{name}': source config has type {cfg.type!r} and device"
                              f" {cfg.device!r}; a camera needs type: camera and a device")
        return cls(name, cfg.device, width=cfg.width, height=cfg.height, fps=cfg.fps,
                   stale_after_s=cfg.stale_after_s, frozen_after_s=cfg.frozen_after_s)

    # -- opening -----------------------------------------------------------------------------
    def _describe(self) -> str:
        if str(self._resolved) != str(self.device):
            return f"camera '{self.name}' (device {self.device} -> {self._resolved})"
        return f"camera '{self.name}' (device {self.device})"

    def _open_capture(self) -> Capture:
        """Resolve the device again (a re-plugged camera may get a new /dev/videoN) and open it."""
        self._resolved, api = resolve_device(self.device)
        try:
            cap = self._factory(self._resolved, api)
        except Exception as exc:  # cv2.error for bad arguments; a fake may raise anything
            raise CameraError(f"{self._describe()} could not be opened: {exc}") from exc
        if not cap.isOpened():
            _release_quietly(cap)
            hint = ("is it connected? is another process using it?"
                    if isinstance(self._resolved, int) or api == cv2.CAP_V4L2
                    else "does the file exist, and can OpenCV's FFmpeg backend read it?")
            raise CameraError(f"{self._describe()} could not be opened; {hint}")
        is_device = isinstance(self._resolved, int) or api == cv2.CAP_V4L2
        if is_device:  # USB cameras deliver 720p at full rate only as MJPG; set it before the size
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*"MJPG"))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        if self.fps is not None:
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        obtained = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
                    float(cap.get(cv2.CAP_PROP_FPS)))
        if obtained != self._obtained:  # log once, and again only if a reopen gives another mode
            self._obtained = obtained
            level = logging.WARNING if is_device and obtained[:2] != (self.width, self.height) \
                else logging.INFO
            log.log(level, "%s opened at %dx%d, %.1f fps (requested %dx%d%s)", self._describe(),
                    *obtained, self.width, self.height, f", {self.fps} fps" if self.fps else "")
        return cap

    def _open(self) -> None:
        self._cap = self._open_capture()
        self._opened_t = time.monotonic()

    def _release(self) -> None:
        if self._cap is not None:
            _release_quietly(self._cap)
            self._cap = None

    # -- reading (reader thread) -------------------------------------------------------------
    def _grab(self) -> tuple[np.ndarray, str]:
        while not self._stop.is_set():
            if self._cap is None:
                self._try_reopen()
                continue
            try:
                ok, image = self._cap.read()
                why = "read() returned no frame"
            # cv2.error, or OSError from a vanished device: any failure here is a drop, not a bug
            except Exception as exc:
                ok, image, why = False, None, f"read() raised {exc!r}"
            now = time.monotonic()
            if ok and image is not None and image.size:
                self._on_frame(image, now)
                return image, ""
            self._on_drop(why)
        raise SourceClosedError(f"camera '{self.name}' was closed")

    def _on_frame(self, image: np.ndarray, now: float) -> None:
        prev, self._grab_t = self._grab_t, now
        if self._down_since is not None:
            self.reconnects += 1
            log.info("%s reconnected after %.1f s (%d attempts)", self._describe(),
                     now - self._down_since, self._attempt)
            self._down_since, self._attempt = None, 0
            self._delay = self.reconnect_backoff_s[0]
        sig = np.ascontiguousarray(image[::16, ::16]).tobytes()  # cheap: ~11 kB at 720p
        if sig != self._last_sig:
            self._last_sig, self._same_since = sig, None
        elif self._same_since is None:
            self._same_since = prev

    def _on_drop(self, why: str) -> None:
        if self._cap is not None:
            _release_quietly(self._cap)
            self._cap = None
        self._last_sig = self._same_since = None
        if self._down_since is None:  # warn once per outage
            self._down_since, self._attempt = time.monotonic(), 1
            self.last_error = f"camera dropped: {why}"
            log.warning("%s dropped (%s); reconnecting", self._describe(), why)
        else:  # reopened, but read() failed again
            self._attempt += 1

    def _try_reopen(self) -> None:
        if self._stop.wait(self._delay):
            return
        self._delay = min(self._delay * 2, self.reconnect_backoff_s[1])
        try:
            self._cap = self._open_capture()
        except CameraError as exc:
            self._attempt += 1
            log.debug("%s (attempt %d)", exc, self._attempt)

    def _publish(self, image: np.ndarray, tag: str = "",
                 capture_time_s: float | None = None) -> Frame:
        # the capture time is the one taken right after read() returned, not at publishing
        when = self._grab_t if capture_time_s is None else capture_time_s
        return super()._publish(image, tag, when)

    # -- status --------------------------------------------------------------------------------
    def frozen_for_s(self) -> float:
        """How long the frames have been identical (0.0 while they change)."""
        same, last = self._same_since, self._grab_t
        return 0.0 if same is None or last is None else max(0.0, last - same)

    def problem(self) -> str:
        if not self.running:
            return ""
        now = time.monotonic()
        down = self._down_since
        if down is not None:
            return (f"camera disconnected since {now - down:.1f} s,"
                    f" reconnecting (attempt {self._attempt})")
        last = self._grab_t if self._grab_t is not None else self._opened_t
        if last is not None and now - last > self.stale_after_s:
            return f"camera gave no frame for {now - last:.1f} s (read() blocks: driver hung?)"
        frozen = self.frozen_for_s()
        if frozen > self.frozen_after_s:
            return f"camera frozen: identical frames for {frozen:.1f} s"
        return ""

    def latest(self, max_age_s: float) -> Frame:
        """The newest frame if younger than ``max_age_s`` and not frozen, else StaleFrameError."""
        frame = super().latest(max_age_s)
        frozen = self.frozen_for_s()
        if frozen > self.frozen_after_s:
            raise StaleFrameError(
                f"{self._describe()} is frozen: identical frames for {frozen:.1f} s (newest"
                f" #{frame.index}); check its cable and power, or replug it")
        return frame

    def health(self) -> dict:
        out = super().health()
        obtained = self._obtained or (0, 0, 0.0)
        out.update(device=str(self.device), resolved_device=str(self._resolved),
                   connected=self._down_since is None and self._cap is not None,
                   reconnects=self.reconnects, frozen=self.frozen_for_s() > self.frozen_after_s,
                   width=obtained[0], height=obtained[1], fps=obtained[2])
        return out


def _release_quietly(cap: Capture) -> None:
    try:
        cap.release()
    except Exception as exc:  # releasing a vanished device can raise; it is gone either way
        log.debug("release() failed: %r", exc)
