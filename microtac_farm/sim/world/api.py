"""The world's interface in plain types: what the mock hand and arm command and the simulated
fingertips query. The same object serves in-process (lock-step tests) and behind Pyro5
(``microtac_farm.sim.world.service``), so the mock adapters cannot tell the two apart.

Example::

    api = WorldAPI(World(WorldParams()))
    api.command_hand(7400)
    api.advance(0.5)              # lock-step only; the service advances in real time
    api.contact_state("index")    # {'time_s': ..., 'z_mm': ..., 'fz_n': ..., ...}
"""

from __future__ import annotations

import threading
from typing import Optional

from scipy.spatial.transform import Rotation

from microtac_farm import FINGERS
from microtac_farm.sim.twin.contact import contact_to_dict
from microtac_farm.sim.world.params import WorldParams
from microtac_farm.sim.world.world import World


def _floats(values) -> list[float]:
    return [float(v) for v in values]


class WorldAPI:
    def __init__(self, world: Optional[World] = None):
        self.world = world or World(WorldParams())
        self.lock = threading.RLock()

    # ---- hand -------------------------------------------------------------------------------
    def hand_limits(self) -> list[int]:
        return [int(v) for v in self.world.params.hand.limits_ticks]

    def activate_hand(self, on: bool = True) -> None:
        with self.lock:
            self.world.activate_hand(bool(on))

    def command_hand(self, position_ticks: float) -> int:
        with self.lock:
            return self.world.command_hand(float(position_ticks))

    def hand_state(self) -> dict:
        with self.lock:
            w = self.world
            return {"position_ticks": int(round(w.hand_position_ticks)),
                    "command_ticks": int(round(w.hand_command_ticks)),
                    # the motor's current follows its load: the grasp force through the tendon
                    "current_ma": int(round(40.0 + 110.0 * w.grasp_force_n())),
                    "active": bool(w.hand_active)}

    # ---- arm --------------------------------------------------------------------------------
    def arm_state(self) -> dict:
        with self.lock:
            a = self.world.arm
            return {"pose": _floats([*a.position_m, *a.rotation.as_rotvec()]),
                    "velocity": _floats(a.velocity), "fault": a.fault,
                    "moving": bool(self.world.arm_moving())}

    def command_arm_velocity(self, velocity: list, acceleration: float = 0.5, time_s: float = 0.0) -> None:
        with self.lock:
            self.world.command_arm_velocity(_floats(velocity), float(acceleration), float(time_s))

    def command_arm_pose(self, pose: list, speed_m_s: float = 0.1, angular_speed_rad_s: float = 0.5) -> None:
        pose = _floats(pose)
        with self.lock:
            self.world.command_arm_pose(pose[:3], Rotation.from_rotvec(pose[3:6]), float(speed_m_s),
                                        float(angular_speed_rad_s))

    def stop_arm(self) -> None:
        with self.lock:
            self.world.stop_arm()

    # ---- fingertips -------------------------------------------------------------------------
    def contact_state(self, finger: str) -> dict:
        """The fingertip's contact as the world solved it, in plain types (``contact_to_dict``), with
        the world's time; a remote fingertip renders it as it is (``contact_from_dict``)."""
        with self.lock:
            return {"time_s": float(self.world.time_s), **contact_to_dict(self.world.contact(finger))}

    # ---- the experiment's hands on the world ------------------------------------------------
    def add_rice(self, mass_kg: float, duration_s: float = 0.3) -> None:
        with self.lock:
            self.world.add_rice(float(mass_kg), float(duration_s))

    def remove_support(self) -> None:
        with self.lock:
            self.world.remove_support()

    def start_leader(self, waypoints_mm: Optional[list] = None) -> None:
        with self.lock:
            self.world.start_leader(waypoints_mm)

    def truth(self) -> dict:
        with self.lock:
            return self.world.truth()

    def time_s(self) -> float:
        with self.lock:
            return float(self.world.time_s)

    def advance(self, dt_s: float) -> None:
        with self.lock:
            self.world.advance(float(dt_s))

    def reset_world(self, seed: int, obj: str = "cup") -> None:
        """A fresh world (a new trial): same parameters, this seed and object."""
        import dataclasses

        with self.lock:
            self.world = World(dataclasses.replace(self.world.params, seed=int(seed), obj=str(obj)))

    def fingers(self) -> list[str]:
        return list(FINGERS)


__all__ = ["WorldAPI"]
