"""A ceiling on the grasp's normal force from the held object's calibrated crush line.

Not in the paper. Force feedback closes the hand for every newton of shear it feels, however hard
the grasp already squeezes: on a weaker cup than the one it was tuned on, a heavy step of rice drives
the summed normal force over the crush force before the fill has raised it (docs/robustness.md).
The ceiling slows the hand's closing as the grasp nears a share of the crush force at the fill
the grasp's load says, and opens it above that:

    load_n     = g_x Fx + g_y (Fy + tan(wedge) Fz)   what the grasp carries against gravity
    fill       = (load_n / g - object_mass_kg) / capacity_kg, in [0, 1]
    ceiling_n  = share * (crush_empty_n + (crush_full_n - crush_empty_n) * fill)
    closing   <= gain_ticks_per_s_per_n * (ceiling_n - Fz)      ticks/s (negative: open)

``g_x, g_y`` are gravity's direction cosines along the grasp frame's x and y (upright 0 and 1: the
shear along y and the wedge, the cup's taper along its axis, carry the weight). What the PID asks
beyond the bound is dropped, not owed later, as under ``max_closing_rate_ticks_per_s``.

The crush line, capacity and wedge are the object's calibration (``GripCeilingConfig``); the
fingertips' forces are what they read, so a fingertip that under-reads the shear under-estimates
the fill and lowers the ceiling, never raises it.

**The share.** ``fraction`` throughout; with ``fast_fraction``, that lower share while the shear
rate has been over ``fast_rate_n_per_s`` within the last ``fast_hold_s``. A load that arrives at
once (a step of rice: 2-6 N/s of shear) drives the normal force by the PID's overshoot, far past
what holds the load, so its ceiling can sit low; a load that arrives slowly (a ramp: under 0.5 N/s)
is held to the paper's 0.25 N/s by the grip itself, which rises with the load and needs the room.

**The slip floor** (``SlipFloorConfig``, its own key) is the ceiling's counterpart: the hand opens no
faster than ``gain_ticks_per_s_per_n`` times the grip left over

    floor_n = margin * |(Fx, Fy)| / friction

the normal force that holds the shear the fingertips feel at the lowest friction expected, and
closes by as much under it. Tilted, the cup's wedge no longer carries its weight and the shear
carries it all: as the rice pours out the pair gives back grip for the shear that goes, faster than
the load on friction falls, and the cup slides out. While it slides the shear is the friction,
``mu Fz``, so the floor is ``margin mu / friction`` of Fz: over it on any surface rougher than
``friction / margin``, and the hand closes. Where floor and ceiling cross, the ceiling wins.

Example:

>>> from control_pc.controllers.config import GripCeilingConfig, SlipFloorConfig
>>> c = GripCeilingConfig(fraction=0.7)
>>> load = load_n(c, fx_n=0.0, fy_n=1.5, fz_n=7.0)   # upright: about 300 g carried
>>> round(ceiling_n(c, load), 2)                     # 0.7 of the full cup's crush force
6.21
>>> GripCeiling(c).closing_limit_ticks_per_s(0.0, load, fz_n=7.0, rate_n_per_s=0.1) < 0   # over it: open
True
"""

from __future__ import annotations

import math
from typing import Optional

from control_pc.controllers.config import GripCeilingConfig, SlipFloorConfig

G_M_S2 = 9.81


def load_n(config: GripCeilingConfig, fx_n: float, fy_n: float, fz_n: float, g_x: float = 0.0,
           g_y: float = 1.0) -> float:
    """What the grasp carries against gravity (N, at least 0): the shear along it and the wedge's
    share of the normal force along the object's axis (the grasp frame's y)."""
    wedge = math.tan(math.radians(config.wedge_deg)) * max(float(fz_n), 0.0)
    return max(g_x * float(fx_n) + g_y * (float(fy_n) + wedge), 0.0)


def ceiling_n(config: GripCeilingConfig, load_n: float, fraction: Optional[float] = None) -> float:
    """``fraction`` (default the config's) of the crush force at the fill ``load_n`` says."""
    fill = (float(load_n) / G_M_S2 - config.object_mass_kg) / config.capacity_kg
    fill = min(max(fill, 0.0), 1.0)
    share = config.fraction if fraction is None else fraction
    return share * (config.crush_empty_n + (config.crush_full_n - config.crush_empty_n) * fill)


class GripCeiling:
    """``closing_limit_ticks_per_s(time_s, load_n, fz_n, rate_n_per_s)`` each tick; keeps
    when the shear rate was last fast (for ``fast_fraction``)."""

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

    def closing_limit_ticks_per_s(self, time_s: float, load_n: float, fz_n: float,
                                  rate_n_per_s: Optional[float]) -> float:
        """The fastest the command may close (ticks/s; negative: it must open that fast)."""
        share = self.fraction(time_s, rate_n_per_s)
        margin_n = ceiling_n(self.config, load_n, share) - float(fz_n)
        return self.config.gain_ticks_per_s_per_n * margin_n


def slip_floor_n(config: SlipFloorConfig, fx_n: float, fy_n: float) -> float:
    """The normal force that holds the shear felt at the config's friction, times its margin."""
    return config.margin * math.hypot(float(fx_n), float(fy_n)) / config.friction


def opening_limit_ticks_per_s(config: SlipFloorConfig, fx_n: float, fy_n: float, fz_n: float) -> float:
    """The fastest the command may open (a negative rate, ticks/s; positive: it must close that fast)."""
    return config.gain_ticks_per_s_per_n * (slip_floor_n(config, fx_n, fy_n) - float(fz_n))
