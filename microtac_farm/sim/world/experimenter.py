"""The simulated experimenter: the world does what the person at the rig would (adds the rice, takes
the stand away, leads the bar), through ``WorldAPI`` in-process or a proxy of the world service.

``control_pc.experiments.rig.ConsoleExperimenter`` is the real rig's: a person asked on the console.
Both offer the same calls, so a procedure is written once.
"""

from __future__ import annotations

from typing import Optional


class WorldExperimenter:
    """The simulated world does what the person would (through ``WorldAPI``, local or a proxy)."""

    has_truth = True

    def __init__(self, api):
        self.api = api

    def add_rice(self, mass_kg: float, duration_s: float) -> None:
        self.api.add_rice(float(mass_kg), float(duration_s))

    def remove_support(self) -> None:
        self.api.remove_support()

    def start_leader(self, waypoints_mm: Optional[list] = None) -> None:
        self.api.start_leader(waypoints_mm)

    def reset(self, seed: int, obj: str) -> None:
        self.api.reset_world(int(seed), obj)

    def truth(self) -> dict:
        return self.api.truth()
