"""Mock hand and arm: ordinary backends that act on the simulated world, in-process
(``WorldAPI``, lock-step) or over Pyro5 (a proxy to ``farm world``); they cannot tell which.

Example::

    api = WorldAPI()
    hand, arm = MockHand(api), MockArm(api)
    hand.activate(); hand.set_position(7400)
    arm.speed_l([0.01, 0, 0, 0, 0, 0])
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from control_pc.hardware.base import Arm, ArmFaultError, Hand


class MockHand(Hand):
    name = "mock SoftHand"

    def __init__(self, world):
        self.world = world
        self._limits = tuple(int(v) for v in world.hand_limits())

    @property
    def limits_ticks(self) -> tuple[int, int]:
        return self._limits

    def activate(self) -> None:
        self.world.activate_hand(True)

    def deactivate(self) -> None:
        self.world.activate_hand(False)

    def set_position(self, position_ticks: float) -> int:
        return int(self.world.command_hand(self.clamp(position_ticks)))

    def position_ticks(self) -> int:
        return int(self.world.hand_state()["position_ticks"])

    def current_ma(self) -> int:
        return int(self.world.hand_state()["current_ma"])

    def describe(self) -> dict:
        state = self.world.hand_state()
        return {"name": self.name, "identity": "the simulated world's hand",
                "limits_ticks": list(self._limits), "position_ticks": int(state["position_ticks"]),
                "current_ma": int(state["current_ma"])}


class MockArm(Arm):
    name = "mock UR5"

    def __init__(self, world, max_speed_m_s: float = 0.25, max_angular_rad_s: float = 1.0):
        self.world = world
        self.max_speed_m_s, self.max_angular_rad_s = max_speed_m_s, max_angular_rad_s

    def tcp_pose(self) -> np.ndarray:
        return np.asarray(self.world.arm_state()["pose"], dtype=float)

    def _check(self) -> None:
        fault = self.fault()
        if fault:
            self.world.stop_arm()
            raise ArmFaultError(f"{self.name}: {fault}")

    def speed_l(self, velocity: Sequence[float], acceleration: float = 0.5, time_s: float = 0.0) -> None:
        self._check()
        v = np.asarray(velocity, dtype=float)[:6].copy()
        lin, ang = np.linalg.norm(v[:3]), np.linalg.norm(v[3:])
        if lin > self.max_speed_m_s:
            v[:3] *= self.max_speed_m_s / lin
        if ang > self.max_angular_rad_s:
            v[3:] *= self.max_angular_rad_s / ang
        self.world.command_arm_velocity([float(x) for x in v], float(acceleration), float(time_s))

    def move_l(self, pose: Sequence[float], speed: float = 0.1, acceleration: float = 0.5,
               asynchronous: bool = False) -> None:
        """As the UR's moveL: ``speed`` is the tool speed (m/s), and for a move that is mostly a
        rotation it is taken as the rotation's speed (rad/s)."""
        self._check()
        self.world.command_arm_pose([float(x) for x in pose], float(min(speed, self.max_speed_m_s)),
                                    float(min(speed, self.max_angular_rad_s)))
        if not asynchronous:
            import time

            while self.world.arm_state()["moving"]:
                time.sleep(0.005)

    def stop(self) -> None:
        self.world.stop_arm()

    def fault(self) -> str:
        return str(self.world.arm_state()["fault"])

    def moving(self) -> bool:
        return bool(self.world.arm_state()["moving"])

    def describe(self) -> dict:
        state = self.world.arm_state()
        return {"name": self.name, "tcp_pose": [round(float(v), 5) for v in state["pose"]],
                "tcp_speed": [round(float(v), 5) for v in state["velocity"]],
                "moving": bool(state["moving"]), "fault": str(state["fault"])}
