"""The frame-source interface: every backend (camera, replay, simulated) delivers ``Frame`` objects
from a reader thread, so the newest frame is always ready, and offers three explicit ways to read:

- ``next_frame(after_index, timeout_s)``: block for a frame newer than ``after_index``;
- ``latest(max_age_s)``: the newest frame if it is younger than ``max_age_s``, else ``StaleFrameError``;
- ``frames()``: iterate over every new frame until the source ends.

A backend implements ``_open()``, ``_grab()`` (block until the next image, return it with an
optional tag such as the file it came from, and, when it knows better than the moment ``_grab``
returns, the image's capture time) and ``_release()``. Per-frame file errors
(``FrameError``) are logged and counted, and the reader goes on; the source ends on
``SourceClosedError`` (end of a non-looping replay) or on an unexpected error, which readers then see.
"""

from __future__ import annotations

import abc
import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Optional

import numpy as np

from microtac_farm.common.errors import FrameError, SourceClosedError, StaleFrameError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Frame:
    """One captured image. ``capture_time_s`` is ``time.monotonic()`` on the capturing machine."""

    image: np.ndarray
    index: int
    capture_time_s: float
    source: str
    tag: str = ""  # e.g. the file a replayed frame came from


class FrameSource(abc.ABC):
    """Base of every frame source. Use as a context manager, or call ``start()`` and ``close()``."""

    #: consecutive per-frame errors after which the source gives up
    max_consecutive_errors = 25

    def __init__(self, name: str):
        self.name = name
        self._cond = threading.Condition()
        self._latest: Optional[Frame] = None
        self._next_index = 0
        self._thread: Optional[threading.Thread] = None
        self._stop = threading.Event()
        self._ended: Optional[BaseException] = None
        self.frame_errors = 0
        self.last_error: Optional[str] = None

    # -- for backends ----------------------------------------------------------------------
    def _open(self) -> None:  # noqa: B027 - optional hook
        """Acquire the device or files (called in ``start()``, errors propagate to the caller)."""

    @abc.abstractmethod
    def _grab(self) -> tuple:
        """Block until the next image is available and return ``(image, tag)``, or
        ``(image, tag, capture_time_s)`` (``time.monotonic()`` seconds) where the image was taken
        earlier than it is returned: a simulated camera's exposure comes before its rendering."""

    def _release(self) -> None:  # noqa: B027 - optional hook
        """Release the device (called once from the reader thread when it stops)."""

    # -- life cycle --------------------------------------------------------------------------
    def start(self) -> FrameSource:
        if self._ended is not None:
            raise SourceClosedError(f"frame source '{self.name}' has ended; build a new one")
        if self._thread is not None:
            return self
        self._open()
        self._thread = threading.Thread(target=self._run, name=f"source-{self.name}", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        with self._cond:
            if self._ended is None:
                self._ended = SourceClosedError(f"frame source '{self.name}' was closed")
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    def __enter__(self) -> FrameSource:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._ended is None

    def _run(self) -> None:
        consecutive = 0
        try:
            while not self._stop.is_set():
                try:
                    grabbed = self._grab()
                except FrameError as exc:
                    if isinstance(exc, SourceClosedError):
                        raise
                    consecutive += 1
                    self.frame_errors += 1
                    self.last_error = str(exc)
                    log.error("frame source '%s': %s (skipped)", self.name, exc)
                    if consecutive >= self.max_consecutive_errors:
                        raise FrameError(
                            f"frame source '{self.name}': {consecutive} bad frames in a row, giving up;"
                            f" last: {exc}") from exc
                    continue
                if self._stop.is_set():
                    break
                consecutive = 0
                self._publish(*grabbed)
        except BaseException as exc:  # the reader thread must hand every failure to the readers
            with self._cond:
                if self._ended is None:
                    self._ended = exc
                self._cond.notify_all()
            if not isinstance(exc, SourceClosedError):
                log.error("frame source '%s' stopped: %s", self.name, exc)
        finally:
            with self._cond:
                if self._ended is None:
                    self._ended = SourceClosedError(f"frame source '{self.name}' was closed")
                self._cond.notify_all()
            self._release()

    def _publish(self, image: np.ndarray, tag: str = "", capture_time_s: Optional[float] = None) -> Frame:
        image.setflags(write=False)  # shared by every reader: nobody may change it in place
        frame = Frame(image=image, index=self._next_index,
                      capture_time_s=time.monotonic() if capture_time_s is None else capture_time_s,
                      source=self.name, tag=tag)
        with self._cond:
            self._next_index += 1
            self._latest = frame
            self._cond.notify_all()
        return frame

    # -- reading -----------------------------------------------------------------------------
    def next_frame(self, after_index: Optional[int] = None, timeout_s: Optional[float] = None) -> Frame:
        """Block for a frame with index > ``after_index`` (default: newer than the newest now)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            if after_index is None:
                after_index = self._latest.index if self._latest is not None else -1
            while self._latest is None or self._latest.index <= after_index:
                if self._ended is not None:
                    raise self._ended_error()
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    problem = self.problem() or self.last_error
                    raise StaleFrameError(
                        f"frame source '{self.name}' gave no new frame within {timeout_s * 1e3:.0f} ms"
                        + (f" ({problem})" if problem else ""))
                self._cond.wait(remaining)
            return self._latest

    def latest(self, max_age_s: float) -> Frame:
        """The newest frame if younger than ``max_age_s``; ``StaleFrameError`` otherwise."""
        with self._cond:
            frame = self._latest
            ended = self._ended
        if ended is not None and (frame is None or not isinstance(ended, SourceClosedError)):
            raise self._ended_error()
        if frame is None:
            raise StaleFrameError(f"frame source '{self.name}' has delivered no frame yet")
        age = time.monotonic() - frame.capture_time_s
        if age > max_age_s:
            problem = self.problem()
            raise StaleFrameError(
                f"frame source '{self.name}': newest frame #{frame.index} is {age * 1e3:.0f} ms old"
                f" (limit {max_age_s * 1e3:.0f} ms)" + (f"; {problem}" if problem else ""))
        return frame

    def frames(self, timeout_s: Optional[float] = None) -> Iterator[Frame]:
        """Every new frame in turn until the source ends (a replay's end stops the iteration)."""
        index = -1
        while True:
            try:
                frame = self.next_frame(index, timeout_s)
            except SourceClosedError:
                return
            index = frame.index
            yield frame

    def _ended_error(self) -> BaseException:
        err = self._ended
        if isinstance(err, FrameError):
            return err
        return FrameError(f"frame source '{self.name}' failed: {err!r}")

    def problem(self) -> str:
        """A short description of what is wrong with the source now, or '' (cameras override)."""
        return ""

    def health(self) -> dict:
        """Plain-typed status for monitoring."""
        latest = self._latest
        return {
            "source": self.name,
            "type": type(self).__name__,
            "frames": self._next_index,
            "frame_errors": self.frame_errors,
            "last_error": self.last_error,
            "problem": self.problem(),
            "running": self.running,
            "latest_index": -1 if latest is None else latest.index,
        }
