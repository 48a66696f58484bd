"""One cycle timer for every fixed-rate loop (replay pacing, simulated cameras, the control loop).

It sleeps to absolute deadlines (no drift), and when a tick is late it records an overrun and
restarts the schedule from now instead of bursting to catch up.

Example::

    timer = CycleTimer(1 / 60)
    while running:
        timer.wait()
        step()
    timer.stats()  # {'period_p50_ms': 16.7, 'jitter_p99_ms': ..., 'overruns': 0, ...}
"""

from __future__ import annotations

import collections
import time
from typing import Callable, Optional

import numpy as np


class CycleTimer:
    def __init__(self, period_s: float, history: int = 2048,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        if period_s <= 0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        self.period_s = float(period_s)
        self._clock = clock
        self._sleep = sleep
        self._next: Optional[float] = None
        self._last_tick: Optional[float] = None
        self._periods: collections.deque = collections.deque(maxlen=history)
        self.ticks = 0
        self.overruns = 0

    def reset(self) -> None:
        self._next = None
        self._last_tick = None

    def wait_until(self, deadline_s: float) -> float:
        """Sleep until an absolute monotonic deadline (for irregular schedules); returns now."""
        now = self._clock()
        while now < deadline_s:
            self._sleep(deadline_s - now)
            now = self._clock()
        self._record(now)
        return now

    def wait(self) -> float:
        """Sleep until the next tick; returns the tick's time."""
        now = self._clock()
        if self._next is None:
            self._next = now
        elif now > self._next + self.period_s:
            self.overruns += 1
            self._next = now
        while now < self._next:
            self._sleep(self._next - now)
            now = self._clock()
        self._next += self.period_s
        self._record(now)
        return now

    def _record(self, now: float) -> None:
        if self._last_tick is not None:
            self._periods.append(now - self._last_tick)
        self._last_tick = now
        self.ticks += 1

    def stats(self) -> dict:
        p = np.asarray(self._periods, dtype=float)
        if p.size == 0:
            return {"ticks": self.ticks, "overruns": self.overruns, "period_target_ms": self.period_s * 1e3}
        jitter = np.abs(p - self.period_s)
        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "period_target_ms": self.period_s * 1e3,
            "period_mean_ms": float(p.mean() * 1e3),
            "period_p50_ms": float(np.percentile(p, 50) * 1e3),
            "period_p99_ms": float(np.percentile(p, 99) * 1e3),
            "jitter_p50_ms": float(np.percentile(jitter, 50) * 1e3),
            "jitter_p99_ms": float(np.percentile(jitter, 99) * 1e3),
        }
