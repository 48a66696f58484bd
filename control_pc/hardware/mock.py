"""Mock hand and arm: ordinary backends that act on the simulated world, in-process
(``WorldAPI``, lock-step) or over Pyro5 (a proxy to ``farm world``); they cannot tell which.

Each state query is a world call by default. ``mock_rig(world, state_max_age_s)`` gives a hand and
an arm that share one ``rig_state`` call (hand and arm together) for the queries of one control tick:
a state read is reused for ``state_max_age_s`` of wall-clock time unless a command went to that part
since, so a tick costs three world calls (the state, the hand's command, the arm's) instead of five.
Only for a world that runs in real time (the world service): a lock-step world advances between
ticks that are microseconds apart, so it keeps the default.

Example::

    api = WorldAPI()
    hand, arm = MockHand(api), MockArm(api)
    hand.activate(); hand.set_position(7400)
    arm.speed_l([0.01, 0, 0, 0, 0, 0])
    hand, arm = mock_rig(WorldClient(uri), state_max_age_s=0.005)   # on the world service
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from typing import Callable, Optional

import numpy as np

from control_pc.hardware.base import Arm, ArmFaultError, Hand


class WorldState:
    """The hand's and the arm's state as the mock adapters read them (see the module doc)."""

    def __init__(self, world, max_age_s: float = 0.0, clock: Callable[[], float] = time.monotonic):
        if not max_age_s >= 0:
            raise ValueError(f"state_max_age_s must be >= 0 seconds, got {max_age_s!r}")
        self.world, self.max_age_s, self.clock = world, float(max_age_s), clock
        self._lock = threading.Lock()
        self._state: dict = {}  # part -> (read at, state)

    def _read(self, part: str) -> dict:
        if self.max_age_s == 0:
            return self.world.hand_state() if part == "hand" else self.world.arm_state()
        with self._lock:
            now = self.clock()
            hit = self._state.get(part)
            if hit is not None and now - hit[0] <= self.max_age_s:
                return hit[1]
            both = self.world.rig_state()
            self._state = {"hand": (now, both["hand"]), "arm": (now, both["arm"])}
            return both[part]

    def hand(self) -> dict:
        return self._read("hand")

    def arm(self) -> dict:
        return self._read("arm")

    def commanded(self, part: str) -> None:
        """A command went to ``part``: its next query reads the world again."""
        with self._lock:
            self._state.pop(part, None)


class MockHand(Hand):
    name = "mock SoftHand"

    def __init__(self, world, state: Optional[WorldState] = None):
        self.world = world
        self.state = state or WorldState(world)
        self._limits = tuple(int(v) for v in world.hand_limits())

    @property
    def limits_ticks(self) -> tuple[int, int]:
        return self._limits

    def activate(self) -> None:
        self.state.commanded("hand")
        self.world.activate_hand(True)

    def deactivate(self) -> None:
        self.state.commanded("hand")
        self.world.activate_hand(False)

    def set_position(self, position_ticks: float) -> int:
        self.state.commanded("hand")
        return int(self.world.command_hand(self.clamp(position_ticks)))

    def position_ticks(self) -> int:
        return int(self.state.hand()["position_ticks"])

    def current_ma(self) -> int:
        return int(self.state.hand()["current_ma"])

    def describe(self) -> dict:
        state = self.world.hand_state()
        return {"name": self.name, "identity": "the simulated world's hand",
                "limits_ticks": list(self._limits), "position_ticks": int(state["position_ticks"]),
                "current_ma": int(state["current_ma"])}


class MockArm(Arm):
    name = "mock UR5"

    def __init__(self, world, max_speed_m_s: float = 0.25, max_angular_rad_s: float = 1.0,
                 state: Optional[WorldState] = None):
        self.world = world
        self.state = state or WorldState(world)
        self.max_speed_m_s, self.max_angular_rad_s = max_speed_m_s, max_angular_rad_s

    def tcp_pose(self) -> np.ndarray:
        return np.asarray(self.state.arm()["pose"], dtype=float)

    def _check(self) -> None:
        fault = self.fault()
        if fault:
            self.state.commanded("arm")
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
        self.state.commanded("arm")
        self.world.command_arm_velocity([float(x) for x in v], float(acceleration), float(time_s))

    def move_l(self, pose: Sequence[float], speed: float = 0.1, acceleration: float = 0.5,
               asynchronous: bool = False) -> None:
        """As the UR's moveL: ``speed`` is the tool speed (m/s), and for a move that is mostly a
        rotation it is taken as the rotation's speed (rad/s)."""
        self._check()
        self.state.commanded("arm")
        self.world.command_arm_pose([float(x) for x in pose], float(min(speed, self.max_speed_m_s)),
                                    float(min(speed, self.max_angular_rad_s)))
        if not asynchronous:
            import time

            while self.world.arm_state()["moving"]:
                time.sleep(0.005)

    def stop(self) -> None:
        self.state.commanded("arm")
        self.world.stop_arm()

    def fault(self) -> str:
        return str(self.state.arm()["fault"])

    def moving(self) -> bool:
        return bool(self.state.arm()["moving"])

    def describe(self) -> dict:
        state = self.world.arm_state()
        return {"name": self.name, "tcp_pose": [round(float(v), 5) for v in state["pose"]],
                "tcp_speed": [round(float(v), 5) for v in state["velocity"]],
                "moving": bool(state["moving"]), "fault": str(state["fault"])}


def mock_rig(world, state_max_age_s: float = 0.0) -> tuple[MockHand, MockArm]:
    """A mock hand and arm sharing one ``WorldState`` (see the module doc)."""
    state = WorldState(world, state_max_age_s)
    return MockHand(world, state), MockArm(world, state=state)
