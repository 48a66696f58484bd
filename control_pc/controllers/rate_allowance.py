"""A shear-rate allowance for slow loading: the hand closes for the rate above it, not for all of it.

Not in the paper. Under a ramp of load the paper's PID closes the hand for every newton per second
of shear rate it feels, so the read rate stays at 0.4-0.6 of the load's and the grip takes the rest:
about 2.7 N of normal force per newton of load (docs/robustness.md). The ramp's criterion is only
that the rate stays under 0.25 N/s; each newton per second the rate is let to rise is a newton per
second of load the grip does not have to carry through the wedge (tan(12 deg): 4.7 N of grip per
newton of load). On a cup weaker than calibrated that grip is what crushes it.

The allowance ``A`` (N/s) adapts while the load rises slowly, until the rate sits at the target:

    dA/dt = (target - rate) / adapt_s      while on <= rate < fast,   A in [0, target]
    dA/dt = -A / decay_s                   while rate < on            (the load has stopped)
    A = 0                                  for hold_s after |rate| >= fast   (a step: its settling
                                                                              is judged, not its rate)

and the PID's closing request ``u`` (ticks/s before ``output_scale``) loses ``kp x A``, to no less
than zero; a request to open is left as it is. The PID is linear, so this is the PID on the error
``rate - A`` for its proportional part, the part that sets the grip: the grip stops rising for the
first ``A`` N/s of shear rate. The loop's own gain (K_P) is unchanged; ``A`` moves over about a
second, slower than the loop (the window's 0.25 s and the readings' latency).

The grip this saves is the margin to slip: the slip floor (``grip_ceiling.slip_floor_n``) bounds it
from below where the shear grows toward the friction.

Example:

>>> from control_pc.controllers.config import RateAllowanceConfig
>>> a = RateAllowance(RateAllowanceConfig(target_n_per_s=0.2, adapt_s=0.5))
>>> for i in range(60):            # a second of slow loading at 0.1 N/s: A grows toward the target
...     allowance = a.update(i / 60, 0.1)
>>> 0.15 < allowance <= 0.2
True
>>> reduced_request(u=20.0, kp=110.0, allowance_n_per_s=allowance)   # 20 - 110 A < 0: hold, not open
0.0
>>> a.update(1.1, 2.0)             # a step's rate clears it
0.0
"""

from __future__ import annotations

import math
from typing import Optional

from control_pc.controllers.config import RateAllowanceConfig


class RateAllowance:
    """``update(time_s, rate_n_per_s) -> allowance_n_per_s`` each tick the PID runs."""

    def __init__(self, config: RateAllowanceConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.allowance_n_per_s = 0.0
        self._cleared_until_s = -math.inf
        self._previous_time_s: Optional[float] = None

    def update(self, time_s: float, rate_n_per_s: float) -> float:
        c = self.config
        time_s, rate = float(time_s), float(rate_n_per_s)
        dt = 0.0 if self._previous_time_s is None else max(time_s - self._previous_time_s, 0.0)
        self._previous_time_s = time_s
        if abs(rate) >= c.fast_n_per_s:
            self._cleared_until_s = time_s + c.hold_s
        if time_s <= self._cleared_until_s:
            self.allowance_n_per_s = 0.0
        elif rate >= c.on_n_per_s:
            a = self.allowance_n_per_s + dt * (c.target_n_per_s - rate) / c.adapt_s
            self.allowance_n_per_s = min(max(a, 0.0), c.target_n_per_s)
        else:
            self.allowance_n_per_s *= math.exp(-dt / c.decay_s)
        return self.allowance_n_per_s


def reduced_request(u: float, kp: float, allowance_n_per_s: float) -> float:
    """The PID's output ``u`` less ``kp x allowance`` where it closes the hand (to no less than 0);
    an opening request (``u <= 0``) unchanged."""
    if u <= 0.0:
        return u
    return max(u - kp * allowance_n_per_s, 0.0)
