"""Replay of recorded frames (the lab layout), at a configured rate or at the recorded timestamps.

Example::

    with ReplaySource("index", "../shared/data/tactip_real/cr_tactip/train", rate_hz=60) as src:
        frame = src.next_frame(timeout_s=1.0)
        frame.index, frame.tag  # 0, 'image_1.png'
"""

from __future__ import annotations

import time
from typing import Optional

import numpy as np

from microtac_farm.common.errors import FrameError, SourceClosedError
from microtac_farm.common.recordings import Recording, load_frame, read_recording
from microtac_farm.common.timing import CycleTimer
from microtac_farm.node.sources.base import FrameSource


class ReplaySource(FrameSource):
    def __init__(self, name: str, path: str, rate_hz: Optional[float] = None, loop: bool = True,
                 start: int = 0, recording: Optional[Recording] = None, preload: bool = False):
        super().__init__(name)
        self.path = path
        self.recording = recording or read_recording(path)
        if rate_hz is None and self.recording.times_s is None:
            raise FrameError(f"replay '{name}': {path} has no time_s column, so rate_hz must be set")
        self.rate_hz = rate_hz
        self.loop = loop
        self._start = start % len(self.recording)
        self._position = self._start
        self._timer = CycleTimer(1.0 / rate_hz if rate_hz else 1.0)
        self._t0: Optional[float] = None
        self._offsets = self._recorded_offsets() if rate_hz is None else None
        self._played = 0
        self.preload = preload
        self._decoded: dict[int, np.ndarray] = {}

    @classmethod
    def from_config(cls, name: str, cfg) -> ReplaySource:
        return cls(name, cfg.path, rate_hz=cfg.rate_hz, loop=cfg.loop, start=cfg.start,
                   preload=cfg.preload)

    def _open(self) -> None:
        """With ``preload``, decode every frame now (a corrupt one fails the start, by name)."""
        if self.preload:
            self._decoded = {i: load_frame(p) for i, p in enumerate(self.recording.images)}

    def _recorded_offsets(self) -> np.ndarray:
        t = self.recording.times_s - self.recording.times_s[0]
        period = float(np.median(np.diff(t))) if len(t) > 1 else 1.0 / 30
        return np.append(t, t[-1] + period)  # the last entry is the length of one loop

    def _grab(self) -> tuple[np.ndarray, str]:
        n = len(self.recording)
        if self._played >= n and not self.loop:
            raise SourceClosedError(f"replay '{self.name}' reached the end of {self.path}")
        if self._offsets is None:
            self._timer.wait()
        else:
            if self._t0 is None:
                self._t0 = time.monotonic() - self._offsets[self._position]
            lap, pos = divmod(self._start + self._played, n)
            self._timer.wait_until(self._t0 + lap * self._offsets[-1] + self._offsets[pos])
        position = self._position
        path = self.recording.images[position]
        self._position = (position + 1) % n
        self._played += 1
        image = self._decoded.get(position)
        return (load_frame(path) if image is None else image), path.name

    def health(self) -> dict:
        out = super().health()
        out.update(path=str(self.path), position=self._position, loop=self.loop,
                   rate_hz=self.rate_hz, pacing=self._timer.stats())
        return out
