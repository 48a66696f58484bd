"""Replay of recorded frames (the lab layout), at a configured rate or at the recorded timestamps.

Decoded frames are kept: ``preload`` None (the default) decodes every frame at start when the
decoded recording fits ``PRELOAD_LIMIT_BYTES`` (256 MB), True always, False never; frames not
preloaded are kept as they are first decoded, up to the same limit, so a looping replay decodes
each PNG once. Kept frames are read-only arrays shared by every reading of them.

Example::

    with ReplaySource("index", "../shared/data/tactip_real/cr_tactip/train", rate_hz=60) as src:
        frame = src.next_frame(timeout_s=1.0)
        frame.index, frame.tag  # 0, 'image_1.png'
"""

from __future__ import annotations

import time
from typing import Optional

import numpy as np

from microtac_farm.common.errors import CorruptFrameError, FrameError, SourceClosedError
from microtac_farm.common.recordings import Recording, load_frame, read_recording
from microtac_farm.common.timing import CycleTimer
from microtac_farm.node.sources.base import FrameSource

#: The most decoded frame data a replay keeps in memory (preloaded or kept as first decoded).
PRELOAD_LIMIT_BYTES = 256 * 2**20


class ReplaySource(FrameSource):
    def __init__(self, name: str, path: str, rate_hz: Optional[float] = None, loop: bool = True,
                 start: int = 0, recording: Optional[Recording] = None, preload: Optional[bool] = None,
                 cache_limit_bytes: int = PRELOAD_LIMIT_BYTES):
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
        if preload not in (None, True, False):
            raise FrameError(f"replay '{name}': preload must be true, false or null (auto), got {preload!r}")
        self.preload = preload
        self.cache_limit_bytes = int(cache_limit_bytes)
        self._decoded: dict[int, np.ndarray] = {}
        self._decoded_bytes = 0
        self._decodes = 0  # PNG decodes since start (after a preload, none)

    @classmethod
    def from_config(cls, name: str, cfg) -> ReplaySource:
        return cls(name, cfg.path, rate_hz=cfg.rate_hz, loop=cfg.loop, start=cfg.start,
                   preload=cfg.preload)

    def _open(self) -> None:
        """Preload (see the module doc): decode every frame now. With ``preload: true`` a corrupt
        frame fails the start, by name; by default it is left to the replay, which skips and counts
        it as it does any corrupt frame."""
        if self.preload is False:
            return
        images = self.recording.images
        for i, path in enumerate(images):
            try:
                image = load_frame(path)
            except CorruptFrameError:
                if self.preload:
                    raise
                continue
            too_big = image.nbytes * len(images) > self.cache_limit_bytes
            if self.preload is None and not self._decoded and too_big:
                return  # too big to preload: frames are kept as they are decoded, up to the limit
            self._keep(i, image, force=True)

    def _keep(self, position: int, image: np.ndarray, force: bool = False) -> np.ndarray:
        if force or self._decoded_bytes + image.nbytes <= self.cache_limit_bytes:
            image.setflags(write=False)
            self._decoded[position] = image
            self._decoded_bytes += image.nbytes
        return image

    @property
    def preloaded(self) -> bool:
        """True when every frame is decoded and kept (a corrupt one never is)."""
        return len(self._decoded) == len(self.recording)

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
        if image is None:
            self._decodes += 1
            image = self._keep(position, load_frame(path))
        return image, path.name

    def health(self) -> dict:
        out = super().health()
        out.update(path=str(self.path), position=self._position, loop=self.loop,
                   rate_hz=self.rate_hz, pacing=self._timer.stats(), preloaded=self.preloaded,
                   kept_frames=len(self._decoded), kept_mb=round(self._decoded_bytes / 2**20, 1),
                   decodes=self._decodes)
        return out
