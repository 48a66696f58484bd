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
from microtac_farm.node import checks
from microtac_farm.sim.twin.contact import contact_to_dict
from microtac_farm.sim.world.params import WorldParams
from microtac_farm.sim.world.world import World

# What a call may ask of the world; the world clamps commands further to the hand's and the arm's
# own limits. Outside these an argument is refused by name (BadArgumentError).
MAX_ABS_TICKS = 100_000.0
MAX_ARM_SPEED = 10.0  # per component of a velocity command: m/s, rad/s
MAX_ARM_REACH_M = 5.0  # per component of a pose's position
MAX_ROTVEC_RAD = 10.0  # per component of a pose's rotation vector
MAX_RICE_KG = 2.0
MAX_DURATION_S = 600.0
MAX_WAYPOINTS, MAX_WAYPOINT_MM = 100, 5000.0
MAX_SEED = 2 ** 32 - 1
OBJECTS = ("cup", "bar")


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
        on = checks.as_bool("activate_hand", "on", on)
        with self.lock:
            self.world.activate_hand(on)

    def command_hand(self, position_ticks: float) -> int:
        ticks = checks.as_float("command_hand", "position_ticks", position_ticks, -MAX_ABS_TICKS,
                                MAX_ABS_TICKS)
        with self.lock:
            return self.world.command_hand(ticks)

    def hand_state(self) -> dict:
        with self.lock:
            w = self.world
            return {"position_ticks": int(round(w.hand_position_ticks)),
                    "command_ticks": int(round(w.hand_command_ticks)),
                    # the motor's current follows its load: the grasp force through the tendon
                    "current_ma": int(round(40.0 + 110.0 * w.grasp_force_n())),
                    "active": bool(w.hand_active)}

    def rig_state(self) -> dict:
        """``{"hand": hand_state(), "arm": arm_state()}`` of one instant, in one call."""
        with self.lock:
            return {"hand": self.hand_state(), "arm": self.arm_state()}

    # ---- arm --------------------------------------------------------------------------------
    def arm_state(self) -> dict:
        with self.lock:
            a = self.world.arm
            return {"pose": _floats([*a.position_m, *a.rotvec()]),
                    "velocity": _floats(a.velocity), "fault": a.fault,
                    "moving": bool(self.world.arm_moving())}

    def command_arm_velocity(self, velocity: list, acceleration: float = 0.5, time_s: float = 0.0) -> None:
        call = "command_arm_velocity"
        velocity = checks.as_floats(call, "velocity", velocity, 6, -MAX_ARM_SPEED, MAX_ARM_SPEED)
        acceleration = checks.as_float(call, "acceleration", acceleration, 0.0, 100.0, lo_open=True)
        time_s = checks.as_float(call, "time_s", time_s, 0.0, MAX_DURATION_S)
        with self.lock:
            self.world.command_arm_velocity(velocity, acceleration, time_s)

    def command_arm_pose(self, pose: list, speed_m_s: float = 0.1, angular_speed_rad_s: float = 0.5) -> None:
        call = "command_arm_pose"
        checks.as_floats(call, "pose", pose, 6, -MAX_ROTVEC_RAD, MAX_ROTVEC_RAD)
        position = checks.as_floats(call, "pose[:3]", list(pose[:3]), 3, -MAX_ARM_REACH_M, MAX_ARM_REACH_M)
        rotvec = _floats(pose[3:6])
        speed_m_s = checks.as_float(call, "speed_m_s", speed_m_s, 0.0, MAX_ARM_SPEED, lo_open=True)
        angular = checks.as_float(call, "angular_speed_rad_s", angular_speed_rad_s, 0.0, MAX_ARM_SPEED,
                                  lo_open=True)
        with self.lock:
            self.world.command_arm_pose(position, Rotation.from_rotvec(rotvec), speed_m_s, angular)

    def stop_arm(self) -> None:
        with self.lock:
            self.world.stop_arm()

    # ---- fingertips -------------------------------------------------------------------------
    def contact_state(self, finger: str) -> dict:
        """The fingertip's contact as the world solved it, in plain types (``contact_to_dict``), with
        the world's time; a remote fingertip renders it as it is (``contact_from_dict``)."""
        finger = checks.as_choice("contact_state", "finger", finger, FINGERS)
        with self.lock:
            return {"time_s": float(self.world.time_s), **contact_to_dict(self.world.contact(finger))}

    # ---- the experiment's hands on the world ------------------------------------------------
    def add_rice(self, mass_kg: float, duration_s: float = 0.3) -> None:
        mass_kg = checks.as_float("add_rice", "mass_kg", mass_kg, 0.0, MAX_RICE_KG)
        duration_s = checks.as_float("add_rice", "duration_s", duration_s, 0.0, MAX_DURATION_S)
        with self.lock:
            self.world.add_rice(mass_kg, duration_s)

    def remove_support(self) -> None:
        with self.lock:
            self.world.remove_support()

    def start_leader(self, waypoints_mm: Optional[list] = None) -> None:
        waypoints_mm = checks.as_waypoints("start_leader", "waypoints_mm", waypoints_mm, MAX_WAYPOINTS,
                                           MAX_WAYPOINT_MM)
        with self.lock:
            self.world.start_leader(waypoints_mm)

    def truth(self) -> dict:
        with self.lock:
            return self.world.truth()

    def time_s(self) -> float:
        with self.lock:
            return float(self.world.time_s)

    def advance(self, dt_s: float) -> None:
        """Integrate ``dt_s`` >= 0 seconds (time never runs backwards)."""
        dt_s = checks.as_float("advance", "dt_s", dt_s, 0.0, MAX_DURATION_S)
        with self.lock:
            self.world.advance(dt_s)

    def reset_world(self, seed: int, obj: str = "cup") -> None:
        """A fresh world (a new trial): same parameters, this seed and object."""
        import dataclasses

        seed = checks.as_int("reset_world", "seed", seed, 0, MAX_SEED)
        obj = checks.as_choice("reset_world", "obj", obj, OBJECTS)
        with self.lock:
            self.world = World(dataclasses.replace(self.world.params, seed=seed, obj=obj))

    def fingers(self) -> list[str]:
        return list(FINGERS)


__all__ = ["WorldAPI"]
