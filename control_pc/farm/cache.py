"""The latest reading of each finger with its age, arrival rate and connection state.

Pure bookkeeping (a lock, no I/O): pollers write, the control loop and ``farm status`` read.
"""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass
from typing import Optional

from control_pc.farm.reading import Reading


@dataclass(frozen=True)
class NodeStatus:
    finger: str
    address: str
    connected: bool
    stale: bool
    rate_hz: float
    age_ms: Optional[float]
    reading: Optional[Reading]
    reason: str  # why it is stale / disconnected, '' when fine
    reconnects: int


class _Entry:
    def __init__(self, window_s: float):
        self.reading: Optional[Reading] = None
        self.arrivals: collections.deque = collections.deque()
        self.address = ""
        self.connected = False
        self.reason = "not connected yet"
        self.reconnects = 0
        self.window_s = window_s


class ReadingCache:
    def __init__(self, stale_after_s: float = 0.1, rate_window_s: float = 1.0):
        self.stale_after_s = stale_after_s
        self.rate_window_s = rate_window_s
        self._lock = threading.Lock()
        self._entries: dict[str, _Entry] = {}

    def _entry(self, finger: str) -> _Entry:
        if finger not in self._entries:
            self._entries[finger] = _Entry(self.rate_window_s)
        return self._entries[finger]

    def fingers(self) -> list[str]:
        with self._lock:
            return list(self._entries)

    def update(self, reading: Reading) -> None:
        """Store a new reading (the poller passes each frame once, so no index check here)."""
        with self._lock:
            e = self._entry(reading.finger)
            e.reading = reading
            e.connected = True
            e.reason = ""
            e.arrivals.append(reading.received_time_s)
            while e.arrivals and e.arrivals[0] < reading.received_time_s - e.window_s:
                e.arrivals.popleft()

    def set_connected(self, finger: str, address: str) -> None:
        with self._lock:
            e = self._entry(finger)
            e.address = address
            if not e.connected:
                e.reconnects += 1 if e.reading is not None else 0
            e.connected = True
            e.reason = ""

    def set_disconnected(self, finger: str, reason: str, address: Optional[str] = None) -> None:
        with self._lock:
            e = self._entry(finger)
            e.connected = False
            e.reason = reason
            e.arrivals.clear()
            if address:
                e.address = address

    def status(self, finger: str, now_s: Optional[float] = None) -> NodeStatus:
        now_s = time.monotonic() if now_s is None else now_s
        with self._lock:
            e = self._entry(finger)
            reading, connected, reason = e.reading, e.connected, e.reason
            arrivals = [t for t in e.arrivals if t >= now_s - e.window_s]
            address, reconnects = e.address, e.reconnects
        age = reading.age_s(now_s) if reading is not None else None
        if len(arrivals) >= 5 and now_s - arrivals[-1] < self.stale_after_s:
            rate = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]) if arrivals[-1] > arrivals[0] else 0.0
        else:
            rate = 0.0
        stale = True
        if not connected:
            reason = reason or "disconnected"
        elif reading is None:
            reason = "no reading yet"
        elif age > self.stale_after_s:
            reason = f"newest reading is {age * 1e3:.0f} ms old (limit {self.stale_after_s * 1e3:.0f} ms)"
        elif reading.problem:
            reason = reading.problem
        else:
            stale, reason = False, ""
        return NodeStatus(finger=finger, address=address, connected=connected, stale=stale,
                          rate_hz=rate, age_ms=None if age is None else age * 1e3, reading=reading,
                          reason=reason, reconnects=reconnects)
