"""Fault injection on the lock-step rig: a fingertip that dies part-way into a phase of a trial
(its node SIGKILLed) and is back after the time its restart takes.

``benchmarks/bench_node_death.py`` runs the paper's trials with one (exp1 mid-ramp, exp2
mid-pour); the embedded default is measured there with a real SIGKILL of a real node.

Example::

    outage = FingertipOutage(tips, ticklog, "ring", phase="input", after_s=2.0, down_s=3.0)
    rig.loop.on_tick = outage  # logs the tick, then kills or revives the fingertip
"""

from __future__ import annotations

import logging
from typing import Optional

from control_pc.control.loop import TickRecord

log = logging.getLogger(__name__)


class FingertipOutage:
    """An ``on_tick`` hook: passes each tick to ``ticklog``, kills ``finger`` once ``after_s``
    (simulated) into the first ``phase`` it sees, and revives it ``down_s`` later (None: never)."""

    def __init__(self, fingertips, ticklog, finger: str, phase: str, after_s: float,
                 down_s: Optional[float]):
        if after_s < 0 or (down_s is not None and down_s < 0):
            raise ValueError(f"after_s and down_s must be >= 0 s, got {after_s}, {down_s}")
        self.tips, self.ticklog, self.finger, self.phase = fingertips, ticklog, finger, phase
        self.after_s, self.down_s = float(after_s), down_s
        self.phase_start_s: Optional[float] = None
        self.killed_at_s: Optional[float] = None
        self.revived_at_s: Optional[float] = None

    def __call__(self, record: TickRecord) -> None:
        self.ticklog(record)
        t = record.time_s
        if self.phase_start_s is None and self.ticklog.phase == self.phase:
            self.phase_start_s = t
        if self.phase_start_s is None:
            return
        if self.killed_at_s is None and t - self.phase_start_s >= self.after_s:
            self.tips.kill(self.finger)
            self.killed_at_s = t
            log.info("fault: fingertip '%s' killed at t=%.3f s (%.1f s into %s)", self.finger, t,
                     t - self.phase_start_s, self.phase)
        elif (self.killed_at_s is not None and self.revived_at_s is None and self.down_s is not None
              and t - self.killed_at_s >= self.down_s):
            self.tips.revive(self.finger)
            self.revived_at_s = t
            log.info("fault: fingertip '%s' back at t=%.3f s", self.finger, t)
