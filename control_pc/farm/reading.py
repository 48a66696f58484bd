"""A sensor reading as the control PC holds it, with its age computed on the control PC's clock.

Monotonic clocks of two machines cannot be compared, so the node stamps each reply with its own
``node_time_s``; the age of the frame is ``node_time_s - capture_time_s`` (on the node) plus the
time since the reply arrived (on the control PC). The one-way network delay (~0.1 ms on a switch)
is not counted.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional

from microtac_farm.common.errors import NoPredictionsError

FORCE_KEYS = ("fx_n", "fy_n", "fz_n")
POSE_KEYS = ("z_mm", "alpha_deg", "beta_deg")


@dataclass(frozen=True)
class Reading:
    finger: str
    frame_index: int
    capture_time_s: float  # node clock
    received_time_s: float  # control-PC clock (time.monotonic())
    node_latency_s: float  # capture -> reply, node clock
    ssim: Optional[float]
    predictions: Optional[dict]  # None: the node runs no model; never read that as zero force
    problem: str = ""

    @classmethod
    def from_wire(cls, data: dict, received_time_s: Optional[float] = None) -> Reading:
        return cls(
            finger=data["finger"],
            frame_index=int(data["frame_index"]),
            capture_time_s=float(data["capture_time_s"]),
            received_time_s=time.monotonic() if received_time_s is None else received_time_s,
            node_latency_s=max(0.0, float(data["node_time_s"]) - float(data["capture_time_s"])),
            ssim=None if data.get("ssim") is None else float(data["ssim"]),
            predictions=None if data.get("predictions") is None else dict(data["predictions"]),
            problem=data.get("problem") or "",
        )

    @property
    def has_predictions(self) -> bool:
        return self.predictions is not None

    def age_s(self, now_s: Optional[float] = None) -> float:
        now_s = time.monotonic() if now_s is None else now_s
        return (now_s - self.received_time_s) + self.node_latency_s

    def value(self, key: str) -> float:
        """One prediction by key (``fz_n``, ``z_mm``...); ``NoPredictionsError`` if there are none."""
        if self.predictions is None:
            raise NoPredictionsError(
                f"reading #{self.frame_index} of '{self.finger}' carries no predictions (no model on"
                " that node): it has no force, which is not zero force")
        if key not in self.predictions:
            raise KeyError(f"'{self.finger}' predicts {sorted(self.predictions)}, not '{key}'")
        return self.predictions[key]

    @property
    def forces_n(self) -> tuple[float, float, float]:
        """(Fx, Fy, Fz) in newtons, sensor frame."""
        return tuple(self.value(k) for k in FORCE_KEYS)
