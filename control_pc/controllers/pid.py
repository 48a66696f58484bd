"""A discrete PID with a filtered derivative, output limits and anti-windup; the caller gives each dt.

``u = kp * e + ki * I + kd * D`` where

- ``I`` is the integral of the error, ``I += e * dt`` (rectangle rule, the new error counts at once);
- ``D`` is the derivative **of the error**, ``(e[k] - e[k-1]) / dt``, passed through a first-order
  low-pass ``D[k] = D[k-1] + dt / (tau + dt) * (raw - D[k-1])`` (backward Euler of ``tau D' + D = raw``;
  ``tau = 0`` leaves it unfiltered; the textbook filter constant ``N`` is ``tau = (kd / kp) / N``).
  The derivative is taken on the error, not on the measurement: every controller here has a fixed
  set point of zero (a rate of change of shear of 0 N/s), so the two differ only in sign and there
  is no set-point kick to avoid. On the first step after ``reset`` the raw derivative is 0 (there is
  no previous error to difference against), so a PID switched on mid-disturbance does not kick.
- Anti-windup is conditional integration: when the output would lie beyond a limit and the error
  would drive it further out, the integral keeps its value. ``integral_limit`` also bounds the
  integral term ``|ki * I|`` in output units, saturated or not.
- The output is clamped to ``output_limits``.

Example:

>>> from control_pc.controllers.pid import PID
>>> pid = PID(kp=2.0, ki=1.0, kd=0.0, output_limits=(-10.0, 10.0))
>>> pid.step(1.0, dt=0.5)  # 2 * 1 + 1 * (1 * 0.5)
2.5
>>> pid.step(1.0, dt=0.5)  # 2 * 1 + 1 * (1 * 0.5 + 1 * 0.5)
3.0
"""

from __future__ import annotations

import math
from typing import Optional

from control_pc.controllers.config import PIDGains


class PID:
    """Discrete PID; ``step(error, dt)`` returns the clamped output. Pure: no clock, no I/O."""

    def __init__(self, kp: float, ki: float = 0.0, kd: float = 0.0, *, derivative_tau_s: float = 0.0,
                 output_limits: Optional[tuple[float, float]] = None,
                 integral_limit: Optional[float] = None) -> None:
        # PIDGains validates the numbers (non-negative gains, ordered limits)
        limits = None if output_limits is None else (float(output_limits[0]), float(output_limits[1]))
        self.gains = PIDGains(kp=float(kp), ki=float(ki), kd=float(kd),
                              derivative_tau_s=float(derivative_tau_s), output_limits=limits,
                              integral_limit=None if integral_limit is None else float(integral_limit))
        self.reset()

    @classmethod
    def from_gains(cls, gains: PIDGains) -> PID:
        return cls(gains.kp, gains.ki, gains.kd, derivative_tau_s=gains.derivative_tau_s,
                   output_limits=gains.output_limits, integral_limit=gains.integral_limit)

    def reset(self) -> None:
        """Forget the integral, the filtered derivative and the previous error."""
        self.integral = 0.0  # integral of the error (error units x seconds)
        self.derivative = 0.0  # filtered derivative of the error (error units per second)
        self._previous_d_input: Optional[float] = None  # what D differentiated last
        self.p_term = self.i_term = self.d_term = 0.0
        self.output = 0.0
        self.saturated = False

    def step(self, error: float, dt: float, derivative_of: Optional[float] = None) -> float:
        """Advance by ``dt`` seconds with the present ``error``; return the (clamped) output.

        ``derivative_of``: the derivative term differentiates this signal instead of ``error``
        (the same quantity estimated with less lag; ``ForceFeedbackConfig.derivative_window_s``).
        Give it on every step or on none."""
        error = float(error)
        dt = float(dt)
        if not math.isfinite(error):
            raise ValueError(f"PID error must be finite, got {error!r}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"PID dt must be a positive number of seconds, got {dt!r}")
        g = self.gains
        d_input = error if derivative_of is None else float(derivative_of)
        if not math.isfinite(d_input):
            raise ValueError(f"PID derivative input must be finite, got {d_input!r}")

        raw = 0.0 if self._previous_d_input is None else (d_input - self._previous_d_input) / dt
        if g.derivative_tau_s > 0:
            self.derivative += dt / (g.derivative_tau_s + dt) * (raw - self.derivative)
        else:
            self.derivative = raw
        self._previous_d_input = d_input

        p = g.kp * error
        d = g.kd * self.derivative
        candidate = self._limit_integral(self.integral + error * dt)
        if g.output_limits is not None and g.ki > 0:
            low, high = g.output_limits
            unclamped = p + g.ki * candidate + d
            if (unclamped > high and error > 0) or (unclamped < low and error < 0):
                candidate = self.integral  # conditional integration: do not wind further into the limit
        self.integral = candidate

        self.p_term, self.i_term, self.d_term = p, g.ki * self.integral, d
        u = p + self.i_term + d
        self.saturated = False
        if g.output_limits is not None:
            low, high = g.output_limits
            if u > high or u < low:
                self.saturated = True
                u = min(max(u, low), high)
        self.output = u
        return u

    def _limit_integral(self, integral: float) -> float:
        g = self.gains
        if g.integral_limit is None or g.ki == 0:
            return integral
        bound = g.integral_limit / g.ki
        return min(max(integral, -bound), bound)
