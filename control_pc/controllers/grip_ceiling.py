"""A ceiling on the grasp's normal force from the held object's calibrated crush line.

Not in the paper. Force feedback closes the hand for every newton of shear it feels, however hard
the grasp already squeezes: on a weaker cup than the one it was tuned on, a heavy step of rice drives
the summed normal force over the crush force before the fill has raised it (docs/robustness.md).
The ceiling closes the hand no faster than ``gain_ticks_per_s_per_n`` times the margin left under
a share of the crush force, and opens it by as much above it:

    load_n    = |(Fx, Fy)| + tan(wedge) Fz          what the grasp carries (shear and wedge)
    fill      = (load_n / g - object_mass_kg) / capacity_kg, in [0, 1]
    ceiling_n = share * (crush_empty_n + (crush_full_n - crush_empty_n) * fill)
    closing   = gain_ticks_per_s_per_n * (ceiling_n - Fz)      ticks/s, the most the command may close

The crush line, capacity and wedge are the object's calibration (``GripCeilingConfig``); the
fingertips' forces are what they read, so a fingertip that under-reads the shear under-estimates
the fill and lowers the ceiling, never raises it.

**The share.** ``fraction`` throughout; with ``fast_fraction``, that lower share while the shear
rate has been over ``fast_rate_n_per_s`` within the last ``fast_hold_s``. A load that arrives at
once (a step of rice: 2-6 N/s of shear) drives the normal force by the PID's overshoot, far past
what holds the load, so its ceiling can sit low; a load that arrives slowly (a ramp: under 0.5 N/s)
is held to the paper's 0.25 N/s by the grip itself, which rises with the load and needs the room.

Example:

>>> from control_pc.controllers.config import GripCeilingConfig
>>> c = GripCeilingConfig(fraction=0.7)
>>> round(ceiling_n(c, shear_n=1.5, fz_n=7.0), 2)   # about 300 g carried: the full cup's line
6.21
>>> limit = GripCeiling(c).closing_limit_ticks_per_s
>>> limit(0.0, shear_n=1.5, fz_n=7.0, rate_n_per_s=0.1) < 0   # over it: open
True
"""

from __future__ import annotations

import math
from typing import Optional

from control_pc.controllers.config import GripCeilingConfig

G_M_S2 = 9.81


def load_n(config: GripCeilingConfig, shear_n: float, fz_n: float) -> float:
    """What the grasp carries: the summed shear's magnitude and the wedge's share of the normal force."""
    return abs(float(shear_n)) + math.tan(math.radians(config.wedge_deg)) * max(float(fz_n), 0.0)


def ceiling_n(config: GripCeilingConfig, shear_n: float, fz_n: float,
              fraction: Optional[float] = None) -> float:
    """``fraction`` (default the config's) of the crush force at the fill the grasp's load says."""
    fill = (load_n(config, shear_n, fz_n) / G_M_S2 - config.object_mass_kg) / config.capacity_kg
    fill = min(max(fill, 0.0), 1.0)
    share = config.fraction if fraction is None else fraction
    return share * (config.crush_empty_n + (config.crush_full_n - config.crush_empty_n) * fill)


class GripCeiling:
    """``closing_limit_ticks_per_s(time_s, shear_n, fz_n, rate_n_per_s)`` each tick; keeps when the
    shear rate was last fast (for ``fast_fraction``)."""

    def __init__(self, config: GripCeilingConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self._fast_until_s = -math.inf

    def fraction(self, time_s: float, rate_n_per_s: Optional[float]) -> float:
        c = self.config
        if c.fast_fraction is None:
            return c.fraction
        if rate_n_per_s is not None and abs(rate_n_per_s) >= c.fast_rate_n_per_s:
            self._fast_until_s = float(time_s) + c.fast_hold_s
        return min(c.fast_fraction, c.fraction) if time_s <= self._fast_until_s else c.fraction

    def closing_limit_ticks_per_s(self, time_s: float, shear_n: float, fz_n: float,
                                  rate_n_per_s: Optional[float]) -> float:
        """The fastest the command may close (ticks/s; negative: it must open that fast)."""
        share = self.fraction(time_s, rate_n_per_s)
        margin_n = ceiling_n(self.config, shear_n, fz_n, share) - float(fz_n)
        return self.config.gain_ticks_per_s_per_n * margin_n
