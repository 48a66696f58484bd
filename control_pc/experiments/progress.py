"""What ``farm run`` tells the person at the console: what it will run and for about how long, one
progress line that logging does not break (stale-reading events grouped into a periodic count), and
a last line that explains the exit status.

Pure text and counting; the runner wires them to its logger and its bar.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Callable, Optional

#: the control loop's own messages that the digest groups
REFUSED, RESUMED = "readings refused", "readings fresh again"


def trial_seconds(exp: str, cfg) -> float:
    """About how many seconds of the rig's clock one trial takes (pre-grasp, a typical gentle grasp,
    the procedure's own phases, the reset): what the start-up line's estimate is made of."""
    g = cfg.grasp
    start = g.pregrasp_s + 2.0 + g.settle_s + 1.0  # a gentle grasp closes in about 2 s; 1 s reset
    if exp == "exp1":
        inputs = list(cfg.inputs)
        pour = sum(cfg.step_duration_s if k == "step" else cfg.ramp_duration_s for k in inputs) / len(inputs)
        return start + pour + cfg.after_s
    if exp == "exp2":
        rotate = cfg.gamma_deg / cfg.rotation_speed_deg_s
        return start + cfg.fill_duration_s + 2.0 + 2 * rotate + cfg.hold_s + cfg.after_s
    path = cfg.path_mm
    legs = max(len(path) - 1, 1)
    return start + cfg.settle_window_s + 4.0 * legs + cfg.after_release_s  # the leader: about 4 s a leg


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def start_line(exp: str, plan: list, cfg, rig: str, speed: float = 1.0) -> str:
    """``exp1: 32 trials (30 + 2 baselines) on the embedded rig, about 25 s each: about 27 min at
    0.5x real time``; the lock-step rig's wall time depends on this machine, so it gives the
    simulated time."""
    names = [name for name, _ in plan]
    baselines = sum(1 for n in names if n.startswith(("constant-", "pour-unscaled", "lead-constant")))
    per = trial_seconds(exp, cfg)
    sim = per * len(names)
    what = f"{len(names)} trial{'s' if len(names) != 1 else ''}"
    if baselines:
        what += f" ({len(names) - baselines} + {baselines} baseline{'s' if baselines != 1 else ''})"
    head = f"{exp}: {what} on the {rig} rig, about {per:.0f} s each"
    if rig == "lockstep":
        return (f"{head}: about {_duration(sim)} of simulated time (the wall time depends on this"
                " machine; the bar's ETA follows after the first trial)")
    scale = f" at {speed:g}x real time" if speed != 1 else ""
    return f"{head}: about {_duration(sim / speed)}{scale}"


def verdict_line(results: list, total: int, interrupted: bool, status: int,
                 ended: Optional[str] = None) -> str:
    """The run's last line: why it exits with ``status``. ``passed`` True is a pass, False a miss,
    anything else (None: the outcome could not be judged) is counted apart."""
    done = len(results)
    judged = [r for r in results if isinstance(r.get("passed"), bool)]
    missed = [r for r in judged if not r["passed"]]
    unjudged = done - len(judged)
    parts = []
    if interrupted:
        parts.append(f"interrupted after {done} of {total} trials")
    elif ended:  # the one line that says what ended it
        parts.append(f"the run ended after {done} of {total} trials: {ended}")
    if missed:
        names = ", ".join(r["trial"] for r in missed[:4]) + (", ..." if len(missed) > 4 else "")
        parts.append(f"{len(missed)} of {done} trials missed the paper's criteria ({names})")
    elif judged:
        parts.append("the judged trial met the paper's criteria" if len(judged) == 1
                     else f"all {len(judged)} judged trials met the paper's criteria")
    if unjudged:
        parts.append(f"{unjudged} of {done} trials could not be judged")
    if not done:
        parts.append("no trial finished")
    return "; ".join(parts) + f" (exit status {status})"


class StaleDigest(logging.Filter):
    """Groups the control loop's stale-reading lines into one line every ``every_s``.

    The loop logs each streak of refused readings as it starts ("readings refused ...") and ends
    ("readings fresh again ..."); under load these come many times a second. The filter swallows
    them and, at most every ``every_s`` (and at ``flush()``, after each trial), logs one warning: how
    many streaks, over which seconds of the trial, and the newest reason. ``context()`` gives the
    trial's name and the seconds since it started."""

    def __init__(self, context: Callable[[], tuple], every_s: float = 10.0, clock=time.monotonic,
                 note: str = ""):
        super().__init__()
        self.context, self.every_s, self.clock, self.note = context, float(every_s), clock, note
        self._log = logging.getLogger("control_pc.control.loop.digest")
        self._reset()
        self._last_emit = clock()

    def _reset(self) -> None:
        self.count, self.first_s, self.last_s, self.reason, self.trial = 0, math.nan, math.nan, "", ""

    def filter(self, record: logging.LogRecord) -> bool:
        msg = record.getMessage()
        if msg.startswith(RESUMED):
            return False
        if not msg.startswith(REFUSED) or record.levelno < logging.WARNING:
            return True  # a loop's hold before its first readings is its start, not a loss
        trial, t_s = self.context()
        if self.count and trial != self.trial:
            self.flush()
        self.count += 1
        self.trial = trial
        self.first_s = t_s if self.count == 1 else self.first_s
        self.last_s = t_s
        reason = msg.split(": ", 1)[1] if ": " in msg else msg
        self.reason = reason.split("; holding the hand")[0]
        if self.clock() - self._last_emit >= self.every_s:
            self.flush()
        return False

    def flush(self) -> Optional[str]:
        self._last_emit = self.clock()
        if not self.count:
            return None
        span = (f"at {self.first_s:.1f} s" if self.count == 1 or not math.isfinite(self.last_s)
                else f"between {self.first_s:.1f} and {self.last_s:.1f} s")
        line = (f"{self.trial or 'between trials'}: readings refused {self.count} time"
                f"{'s' if self.count != 1 else ''} {span} into the trial (the hand held, the arm"
                f" stopped); the newest: {self.reason}{self.note}")
        self._reset()
        self._log.warning("%s", line)
        return line
