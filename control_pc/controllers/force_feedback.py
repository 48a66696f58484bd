"""Experiment 1's force-feedback controller: a PID on the rate of change of summed y-shear.

**Error.** ``error = dFy + x_weight * dFx`` in N/s (``ShearRate``: backward difference over
``window_s``, the paper's 50 samples at 60 Hz, divided by the time it spans), set point 0. The paper
takes dFx = 0 with the hand upright, so ``x_weight`` defaults to 0. Nothing happens until the window
is full (the algorithm's ``doNothing()``), and the PID starts from rest on the first full-window tick.

**Incremental output (velocity form).** The error is a rate of change of shear: it returns to zero
once the load stops changing, however much load was added. An absolute ``position = PID(dFy)`` would
therefore release the grasp as soon as the disturbance ends. Instead the PID output ``u`` is a
position *rate* in ticks/s and the command integrates it:

    position_ticks[k] = position_ticks[k-1] + output_scale * u[k] * dt[k]

so the proportional term tightens the grasp by ``kp`` ticks per newton of shear added
(``integral of dFy dt = the change of Fy``), independent of the loop rate, and the grasp holds
once the load is steady. ``dt`` is the time between successive calls (their timestamps). The
command integrates from its own previous value, not from the measured position, so the motor's lag
does not swallow increments; the ``position_ticks`` passed in seeds it on every tick until the
window is full. The command is clamped to the hand's limits.

**Derivative window** (``derivative_window_s``, not the paper's). The PID's derivative term
differentiates the shear rate over this shorter window instead of its error (the rate over
``window_s``): the same quantity, with less lag. P and I, and the error returned, keep the window.

**Fingers that drop out.** A frame whose ``rebase_n`` is set (the fingers summed changed,
``GraspFrameTracker``) shifts both shear-rate windows by that step before its sample goes in, so
the error, the PID's derivative and the command go on without a kick.

**Sign.** A positive dFy (the load pulling the object along gravity, i.e. along the grasp frame's
-y, increasing) gives a positive ``u`` and tightens the grasp (more ticks = more closed); a load
that decreases loosens it.

Example:

>>> from control_pc.controllers.force_feedback import ForceFeedback
>>> from control_pc.controllers.grasp_frame import GraspFrame
>>> from control_pc.controllers.config import ForceFeedbackConfig
>>> ff = ForceFeedback(ForceFeedbackConfig(window_s=1.0))
>>> for i in range(51):  # 51 samples at 50 Hz, constant shear: the 1 s window fills, no motion
...     out = ff.step(i * 0.02, GraspFrame(0.0, 1.0, 3.0), position_ticks=8000.0)
>>> out.ready, out.delta_fy_n_per_s, out.position_ticks
(True, 0.0, 8000.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

from control_pc.controllers.config import DEFAULT_POSITION_LIMITS_TICKS, ForceFeedbackConfig, SlipFloorConfig
from control_pc.controllers.grasp_frame import GraspFrame, ShearRate
from control_pc.controllers.grip_ceiling import GripCeiling, load_n, opening_limit_ticks_per_s
from control_pc.controllers.pid import PID
from control_pc.controllers.rate_allowance import RateAllowance, reduced_request


@dataclass(frozen=True)
class ForceFeedbackOutput:
    time_s: float
    position_ticks: float  # the command to send (the seed, unchanged, while not ready)
    ready: bool  # False until the shear-rate window is full: send nothing new
    delta_fx_n_per_s: Optional[float]
    delta_fy_n_per_s: Optional[float]
    error_n_per_s: Optional[float]  # the PID's input
    u: float  # PID output after the rate allowance: ticks/s before output_scale; 0 while not ready


class ForceFeedback:
    """``step(time_s, frame, position_ticks) -> ForceFeedbackOutput``."""

    def __init__(self, config: Optional[ForceFeedbackConfig] = None,
                 position_limits_ticks: tuple[float, float] = DEFAULT_POSITION_LIMITS_TICKS) -> None:
        self.config = config or ForceFeedbackConfig()
        self.position_limits_ticks = check_position_limits(position_limits_ticks)
        self.pid = PID.from_gains(self.config.pid)
        self.shear_rate = ShearRate(method=self.config.rate, window_s=self.config.window_s)
        d_window_s = self.config.derivative_window_s
        self.derivative_rate = None if d_window_s is None else ShearRate(1, self.config.rate, d_window_s)
        ceiling = self.config.grip_ceiling
        self.ceiling = None if ceiling is None else GripCeiling(ceiling)
        allowance = self.config.rate_allowance
        self.allowance = None if allowance is None else RateAllowance(allowance)
        self.reset()

    def reset(self) -> None:
        self.pid.reset()
        self.shear_rate.reset()
        if self.derivative_rate is not None:
            self.derivative_rate.reset()
        if self.ceiling is not None:
            self.ceiling.reset()
        if self.allowance is not None:
            self.allowance.reset()
        self.command_ticks: Optional[float] = None
        self._previous_time_s: Optional[float] = None

    def step(self, time_s: float, frame: GraspFrame, position_ticks: float) -> ForceFeedbackOutput:
        if frame.rebase_n is not None:  # the fingers summed changed: move the history with the sum
            self.shear_rate.shift(frame.rebase_n[0], frame.rebase_n[1])
            if self.derivative_rate is not None:
                self.derivative_rate.shift(frame.rebase_n[0], frame.rebase_n[1])
        rate = self.shear_rate.push(time_s, frame.fx_n, frame.fy_n)
        fast = (None if self.derivative_rate is None
                else self.derivative_rate.push(time_s, frame.fx_n, frame.fy_n))
        dt = None if self._previous_time_s is None else float(time_s) - self._previous_time_s
        self._previous_time_s = float(time_s)
        if rate is None:
            self.command_ticks = clamp_position(position_ticks, self.position_limits_ticks)
            return ForceFeedbackOutput(float(time_s), self.command_ticks, False, None, None, None, 0.0)
        delta_fx, delta_fy = rate
        error = delta_fy + self.config.x_weight * delta_fx
        d_of = None if fast is None else fast[1] + self.config.x_weight * fast[0]
        u = self.pid.step(error, dt, d_of)  # dt is set: a full window holds at least two samples
        if self.allowance is not None:
            u = reduced_request(u, self.config.pid.kp, self.allowance.update(time_s, error))
        cap = closing_cap(self.config.max_closing_rate_ticks_per_s, self.ceiling, time_s, frame,
                          math.hypot(delta_fx, delta_fy))
        self.command_ticks = integrate_position(self.command_ticks, u, dt, self.config.output_scale,
                                                self.position_limits_ticks, cap,
                                                slip_floor_rate(self.config.slip_floor, frame))
        return ForceFeedbackOutput(float(time_s), self.command_ticks, True, delta_fx, delta_fy, error, u)


def integrate_position(position_ticks: float, u: float, dt: float, output_scale: float,
                       limits_ticks: tuple[float, float],
                       max_closing_rate_ticks_per_s: Optional[float] = None,
                       min_rate_ticks_per_s: Optional[float] = None) -> float:
    """``position + output_scale * u * dt``, clamped to ``limits_ticks`` (the velocity-form update);
    with ``max_closing_rate_ticks_per_s``, the rate ``output_scale * u`` closes no faster than that
    (what it asks beyond is dropped, not owed later; opening is not capped; a negative one opens the
    hand at least that fast: the grip ceiling's answer to a grasp above it). ``min_rate_ticks_per_s``
    bounds the rate from below (the slip floor's: open no faster, or close at least that fast);
    the closing cap wins where the two cross."""
    rate_ticks_per_s = output_scale * u
    if min_rate_ticks_per_s is not None:
        rate_ticks_per_s = max(rate_ticks_per_s, min_rate_ticks_per_s)
    if max_closing_rate_ticks_per_s is not None:
        rate_ticks_per_s = min(rate_ticks_per_s, max_closing_rate_ticks_per_s)
    low, high = limits_ticks
    return min(max(position_ticks + rate_ticks_per_s * dt, low), high)


def closing_cap(max_closing_rate_ticks_per_s: Optional[float], ceiling: Optional[GripCeiling],
                time_s: float, frame: GraspFrame, rate_n_per_s: Optional[float],
                g_x: float = 0.0, g_y: float = 1.0) -> Optional[float]:
    """The fastest the command may close this tick (ticks/s): the fixed cap, the grip ceiling's limit
    (negative above the ceiling), the lower of the two, or None for neither. ``g_x, g_y``: gravity's
    direction cosines in the grasp frame (upright 0, 1)."""
    caps = [max_closing_rate_ticks_per_s]
    if ceiling is not None:
        load = load_n(ceiling.config, frame.fx_n, frame.fy_n, frame.fz_n, g_x, g_y)
        caps.append(ceiling.closing_limit_ticks_per_s(time_s, load, frame.fz_n, rate_n_per_s))
    caps = [c for c in caps if c is not None]
    return min(caps) if caps else None


def slip_floor_rate(floor: Optional[SlipFloorConfig], frame: GraspFrame) -> Optional[float]:
    """The slip floor's lower bound on the command's rate this tick (ticks/s), or None without one."""
    return None if floor is None else opening_limit_ticks_per_s(floor, frame.fx_n, frame.fy_n, frame.fz_n)


def clamp_position(position_ticks: float, limits_ticks: tuple[float, float]) -> float:
    position_ticks = float(position_ticks)
    if not math.isfinite(position_ticks):
        raise ValueError(f"hand position must be finite, got {position_ticks!r}")
    low, high = limits_ticks
    return min(max(position_ticks, low), high)


def check_position_limits(limits: tuple[float, float]) -> tuple[float, float]:
    low, high = (float(v) for v in limits)
    if not low < high:
        raise ValueError(f"position_limits_ticks {limits} must be (open, closed) with open < closed")
    return low, high
