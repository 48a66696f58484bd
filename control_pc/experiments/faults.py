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
import tempfile
from pathlib import Path
from typing import Optional

from control_pc.control.loop import TickRecord

log = logging.getLogger(__name__)

#: the phase a fingertip dies in: exp1's rice ramp, exp2's pour
PHASE = {"exp1": "input", "exp2": "pour"}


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


def lockstep_trial(exp: str, index: int, finger: str = "ring", after_s: float = 2.0,
                   down_s: Optional[float] = 3.0, oracle: bool = False, mass_g: float = 200.0,
                   folder: Optional[Path] = None) -> dict:
    """One trial on the lock-step rig with ``finger`` dead from ``after_s`` into the phase for
    ``down_s``; returns the trial's metrics plus the outage's times and the loop's tick counts."""
    from control_pc.cli import build_parser
    from control_pc.controllers import load_gains
    from control_pc.experiments import procedures as proc
    from control_pc.experiments.config import load_experiment_config
    from control_pc.experiments.recording import TickLog
    from control_pc.experiments.runner import build_rig

    argv = ["run", exp, "--rig", "lockstep", "--no-baselines"] + (["--oracle"] if oracle else [])
    args = build_parser().parse_args(argv)
    cfg = load_experiment_config(exp, None, {"trials": 1, "seed": None})
    gains = load_gains()
    with tempfile.TemporaryDirectory() as tmp:
        ticklog = TickLog(Path(folder or tmp) / "ticks.csv")
        rig, _ = build_rig(args, Path(tmp), ticklog)
        outage = FingertipOutage(rig.rig.fingertips, ticklog, finger, PHASE[exp], after_s, down_s)
        rig.loop.on_tick = outage
        if exp == "exp1":
            result = proc.exp1_trial(rig, ticklog, cfg, gains, mass_g, "ramp", index)
        else:
            result = proc.exp2_trial(rig, ticklog, cfg, gains, index)
        rows = ticklog.snapshot()
        timing = ticklog.timing()
        ticklog.close()
    result.update(killed_at_s=outage.killed_at_s, revived_at_s=outage.revived_at_s,
                  degraded_ticks=timing["degraded_ticks"], held_ticks=timing["held_ticks"],
                  ticks=timing["ticks"],
                  fingers_used_while_dead=sorted({r.get("fingers_used") for r in rows
                                                  if r.get("missing", "").startswith(finger)}))
    return result
