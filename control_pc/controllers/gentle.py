"""The gentle grasp: two sequential proportional controllers on the mean SSIM over the sensors.

As in the paper's algorithm "Static Grasp Stabilization" (``establishGrasp``), each tick picks its law
from the present mean SSIM (1 = undeformed, lower = more deformation):

- **approach** (``SSIM >= contact_threshold``, no contact yet): close by a step proportional to the
  distance left to the closed limit, ``k_approach * (closed - position)``, at most
  ``max_approach_step_ticks`` per tick (a constant speed from open, slowing near the closed limit so
  an empty hand stops there);
- **contact** (``SSIM < contact_threshold``): ``position += k_contact_ticks * (SSIM - set_point)``,
  clamped to ``+-max_contact_step_ticks``: too little deformation (SSIM above the set point) closes,
  too much (below it) opens;
- **established** once ``|SSIM - set_point| < tolerance`` for ``hold_ticks`` consecutive contact ticks
  (the algorithm's ``SSIM = setPoint``, with a tolerance and a hold so noise cannot end it early).
  The state then latches and ``step`` keeps returning the last target: hand over to the
  force-feedback controller.

Positions are encoder ticks (larger = more closed); targets are clamped to the hand's limits.
``step`` adds its step to the position it is given (the measured one, normally): the SSIM is the
feedback, so the motor's lag only slows the approach to the set point.

Example:

>>> from control_pc.controllers.gentle import GentleGrasp
>>> grasp = GentleGrasp()
>>> grasp.step(1.0, 0.0), grasp.state  # no contact: the largest approach step, 100 ticks
(100.0, 'approach')
>>> round(grasp.step(0.96, 5000.0), 6), grasp.state  # 5000 + 400 * (0.96 - 0.93)
(5012.0, 'contact')
"""

from __future__ import annotations

import math
from typing import Optional

from control_pc.controllers.config import DEFAULT_POSITION_LIMITS_TICKS, GentleGraspConfig
from control_pc.controllers.force_feedback import check_position_limits

APPROACH = "approach"
CONTACT = "contact"
ESTABLISHED = "established"


class GentleGrasp:
    """``step(mean_ssim, position_ticks) -> target position_ticks``; ``state`` says which law ran."""

    def __init__(self, config: Optional[GentleGraspConfig] = None,
                 position_limits_ticks: tuple[float, float] = DEFAULT_POSITION_LIMITS_TICKS) -> None:
        self.config = config or GentleGraspConfig()
        self.position_limits_ticks = check_position_limits(position_limits_ticks)
        self.reset()

    def reset(self) -> None:
        self.state = APPROACH
        self.ticks_on_set_point = 0
        self.target_ticks: Optional[float] = None

    @property
    def established(self) -> bool:
        return self.state == ESTABLISHED

    def step(self, mean_ssim: float, position_ticks: float) -> float:
        mean_ssim, position_ticks = float(mean_ssim), float(position_ticks)
        if not math.isfinite(mean_ssim):
            raise ValueError(f"mean SSIM must be finite, got {mean_ssim!r}")
        if not math.isfinite(position_ticks):
            raise ValueError(f"hand position must be finite, got {position_ticks!r}")
        if self.state == ESTABLISHED and self.target_ticks is not None:
            return self.target_ticks
        c = self.config
        low, high = self.position_limits_ticks
        if mean_ssim >= c.contact_threshold:
            self.state = APPROACH
            self.ticks_on_set_point = 0
            step = min(max(c.k_approach * (high - position_ticks), 0.0), c.max_approach_step_ticks)
        else:
            self.state = CONTACT
            error = mean_ssim - c.set_point
            step = min(max(c.k_contact_ticks * error, -c.max_contact_step_ticks), c.max_contact_step_ticks)
            self.ticks_on_set_point = self.ticks_on_set_point + 1 if abs(error) < c.tolerance else 0
            if self.ticks_on_set_point >= c.hold_ticks:
                self.state = ESTABLISHED
        self.target_ticks = min(max(position_ticks + step, low), high)
        return self.target_ticks
