"""Experiment 2's controller for a moving robot: two PIDs on the gravity-scaled shear rates.

Each tick, as in the paper's algorithm "Dynamic Grasp Stabilization":

- ``dFx, dFy`` from ``ShearRate`` (50-sample backward difference, N/s);
- ``theta_x, theta_y`` from the grasp frame's rotation in the base frame (``gravity_angles``) and
  ``S = 1 - 2 theta / pi``;
- ``u_x = S_x dFx``, ``u_y = S_y dFy`` (N/s): the shear along gravity counts fully, the shear across
  it (the side effect of the underactuated fingers sliding as the grasp changes) not at all, and
  with the hand upside down (``theta_y > 90 deg``, ``S_y < 0``) the y input is inverted, because the
  load then pulls along +y and *lowers* Fy;
- ``u = PID_x(u_x) + PID_y(u_y)`` (ticks/s, Appendix C gains), applied incrementally to the hand
  position like ``ForceFeedback`` (see that module for why the output is a rate):
  ``position += (output_scale_x * PID_x + output_scale * PID_y) * dt`` (both 1 in the paper's
  reading; ``configs/gains.yaml`` gives PID_y experiment 1's tuned scale, the same controller, and
  PID_x the scale that gives it as many ticks per newton as PID_y).
- With ``floor_at_start`` the command never opens past the position the pair started from: the
  gentle grasp (Algorithm 2's ``establishGrasp()``), the lightest grasp that holds the empty
  object. The pair adds grip for a disturbance and gives it back as the disturbance goes, but a
  fill-rotate-pour cycle does not give back exactly what it took: the S-weighted rates are not the
  change of one quantity (``u_x`` and ``u_y`` weigh the same weight differently at each tilt), and
  once the grasp slips the shear it feels is the friction, which falls as the hand opens, so the
  rate keeps saying "loosen". Without a floor that drift walks the hand open past contact as the
  last of the load goes and drops the object; no disturbance makes the object lighter than it was
  when it was grasped.

Upright this reduces to the y controller (``S_x = 0``), on its side to the x controller (``S_y = 0``).
Nothing happens until the window is full; the angles are reported from the first tick.

Example:

>>> from control_pc.controllers.gravity import upright_rotation
>>> from control_pc.controllers.gravity_scaled import GravityScaledPair
>>> from control_pc.controllers.grasp_frame import GraspFrame
>>> pair = GravityScaledPair()
>>> out = pair.step(0.0, GraspFrame(0.0, 1.0, 3.0), upright_rotation(), position_ticks=8000.0)
>>> out.ready, round(out.s_x, 6), round(out.s_y, 6)
(False, 0.0, 1.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

from control_pc.controllers.config import DEFAULT_POSITION_LIMITS_TICKS, GravityScaledConfig
from control_pc.controllers.force_feedback import (
    check_position_limits,
    clamp_position,
    closing_cap,
    integrate_position,
    slip_floor_rate,
)
from control_pc.controllers.grasp_frame import GraspFrame, ShearRate
from control_pc.controllers.gravity import Orientation, gravity_angles, scale
from control_pc.controllers.grip_ceiling import GripCeiling
from control_pc.controllers.pid import PID


@dataclass(frozen=True)
class GravityScaledOutput:
    time_s: float
    position_ticks: float  # the command to send (the seed, unchanged, while not ready)
    ready: bool
    theta_x_rad: float  # angle between gravity and the grasp frame's x' axis
    theta_y_rad: float  # angle between gravity and the grasp frame's y' axis
    s_x: float
    s_y: float
    delta_fx_n_per_s: Optional[float]
    delta_fy_n_per_s: Optional[float]
    u_x: Optional[float]  # S_x dFx, N/s: PID_x's input
    u_y: Optional[float]  # S_y dFy, N/s: PID_y's input
    pid_x_ticks_per_s: float  # PID_x's output
    pid_y_ticks_per_s: float  # PID_y's output
    u: float  # pid_x + pid_y (before the output scales)


class GravityScaledPair:
    """``step(time_s, frame, orientation, position_ticks) -> GravityScaledOutput``.

    ``orientation`` is the grasp frame's rotation in the base frame: a scipy ``Rotation``, a 3x3
    matrix or static XYZ Euler angles in radians (``rotation_from_ur_pose`` for a UR pose).
    """

    def __init__(self, config: Optional[GravityScaledConfig] = None,
                 position_limits_ticks: tuple[float, float] = DEFAULT_POSITION_LIMITS_TICKS) -> None:
        self.config = config or GravityScaledConfig()
        self.position_limits_ticks = check_position_limits(position_limits_ticks)
        self.pid_x = PID.from_gains(self.config.pid_x)
        self.pid_y = PID.from_gains(self.config.pid_y)
        self.shear_rate = ShearRate(method=self.config.rate, window_s=self.config.window_s)
        ceiling = self.config.grip_ceiling
        self.ceiling = None if ceiling is None else GripCeiling(ceiling)
        self.reset()

    def reset(self) -> None:
        self.pid_x.reset()
        self.pid_y.reset()
        self.shear_rate.reset()
        if self.ceiling is not None:
            self.ceiling.reset()
        self.command_ticks: Optional[float] = None
        self.floor_ticks: Optional[float] = None  # the position the pair started from (floor_at_start)
        self._previous_time_s: Optional[float] = None

    def step(self, time_s: float, frame: GraspFrame, orientation: Orientation,
             position_ticks: float) -> GravityScaledOutput:
        theta_x, theta_y = gravity_angles(orientation)
        s_x, s_y = (scale(theta_x), scale(theta_y)) if self.config.gravity_scaling else (1.0, 1.0)
        if frame.rebase_n is not None:  # the fingers summed changed (see ForceFeedback)
            self.shear_rate.shift(frame.rebase_n[0], frame.rebase_n[1])
        rate = self.shear_rate.push(time_s, frame.fx_n, frame.fy_n)
        dt = None if self._previous_time_s is None else float(time_s) - self._previous_time_s
        self._previous_time_s = float(time_s)
        if rate is None:
            self.command_ticks = clamp_position(position_ticks, self.position_limits_ticks)
            return GravityScaledOutput(float(time_s), self.command_ticks, False, theta_x, theta_y, s_x, s_y,
                                       None, None, None, None, 0.0, 0.0, 0.0)
        delta_fx, delta_fy = rate
        u_x, u_y = s_x * delta_fx, s_y * delta_fy
        out_x = self.pid_x.step(u_x, dt)
        out_y = self.pid_y.step(u_y, dt)
        u = out_x + out_y
        low, high = self.position_limits_ticks
        if self.config.floor_at_start:
            if self.floor_ticks is None:  # the first full window: the seed is where the pair starts
                self.floor_ticks = self.command_ticks
            low = max(low, self.floor_ticks)
        rate_ticks = self.config.output_scale_x * out_x + self.config.output_scale * out_y
        cap = closing_cap(self.config.max_closing_rate_ticks_per_s, self.ceiling, time_s, frame,
                          math.hypot(delta_fx, delta_fy), math.cos(theta_x), math.cos(theta_y))
        self.command_ticks = integrate_position(self.command_ticks, rate_ticks, dt, 1.0, (low, high), cap,
                                                slip_floor_rate(self.config.slip_floor, frame))
        return GravityScaledOutput(float(time_s), self.command_ticks, True, theta_x, theta_y, s_x, s_y,
                                   delta_fx, delta_fy, u_x, u_y, out_x, out_y, u)
