"""The hand and arm interfaces every backend implements: real (SoftHand over serial, UR5 over RTDE)
and mock (acting on the simulated world).

Controllers never see these; the control loop does. Positions are in the hand's encoder ticks
(0 open, about 19000 closed; the limits are read from the device), poses in metres with an
axis-angle rotation vector, as the UR controller reports them.

Example::

    with make_hand(HandConfig(type="mock")) as hand:
        hand.activate()
        hand.set_position(8000)
        hand.position_ticks()
"""

from __future__ import annotations

import abc
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from microtac_farm.common.errors import FarmError


class HardwareError(FarmError):
    """A hand or arm could not be reached, answered wrongly, or reported a fault."""


class HandTimeoutError(HardwareError):
    """The hand did not answer a request in time."""


class ArmFaultError(HardwareError):
    """The arm is protective-stopped, emergency-stopped or otherwise not accepting motion."""


class Hand(abc.ABC):
    """A single-motor hand (the Pisa/IIT SoftHand)."""

    name: str = "hand"

    @property
    @abc.abstractmethod
    def limits_ticks(self) -> tuple[int, int]:
        """(open, closed) position limits, as the device reports them."""

    @abc.abstractmethod
    def activate(self) -> None:
        """Power the motor; the reference becomes the present position."""

    @abc.abstractmethod
    def deactivate(self) -> None: ...

    @abc.abstractmethod
    def set_position(self, position_ticks: float) -> int:
        """Command the motor position; clamps to ``limits_ticks`` and returns what was sent."""

    @abc.abstractmethod
    def position_ticks(self) -> int:
        """The measured motor position."""

    @abc.abstractmethod
    def current_ma(self) -> int:
        """The measured motor current."""

    def describe(self) -> dict:
        """What a bring-up prints: which device this is, its limits, position and current."""
        return {"name": self.name, "limits_ticks": list(self.limits_ticks),
                "position_ticks": int(self.position_ticks()), "current_ma": int(self.current_ma())}

    def clamp(self, position_ticks: float) -> int:
        lo, hi = self.limits_ticks
        return int(round(min(max(float(position_ticks), lo), hi)))

    def close(self) -> None:  # noqa: B027 - a backend without a connection has nothing to release
        """Release the device (the motor is deactivated first where the backend can)."""

    def __enter__(self) -> Hand:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def pose_to_rotation(pose: Sequence[float]) -> Rotation:
    """The rotation of a UR pose ``[x, y, z, rx, ry, rz]`` (rotation vector in radians)."""
    return Rotation.from_rotvec(np.asarray(pose, dtype=float)[3:6])


class Arm(abc.ABC):
    """A 6-DoF arm moved in its base frame (the UR5)."""

    name: str = "arm"

    @abc.abstractmethod
    def tcp_pose(self) -> np.ndarray:
        """The tool pose ``[x, y, z, rx, ry, rz]`` in the base frame (m, rotation vector rad)."""

    def tcp_rotation(self) -> Rotation:
        return pose_to_rotation(self.tcp_pose())

    @abc.abstractmethod
    def speed_l(self, velocity: Sequence[float], acceleration: float = 0.5, time_s: float = 0.0) -> None:
        """Tool velocity ``[vx, vy, vz, wx, wy, wz]`` (m/s, rad/s) in the base frame, clamped to the
        arm's limits; must be re-sent every cycle (the controller stops it otherwise)."""

    @abc.abstractmethod
    def move_l(self, pose: Sequence[float], speed: float = 0.1, acceleration: float = 0.5,
               asynchronous: bool = False) -> None:
        """Linear move to a pose; blocks unless ``asynchronous``."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Decelerate to rest now."""

    @abc.abstractmethod
    def fault(self) -> str:
        """'' when the arm accepts motion, otherwise what is wrong (protective stop, ...)."""

    @abc.abstractmethod
    def moving(self) -> bool:
        """Whether the arm is moving: an asynchronous ``move_l`` under way, or not yet at rest."""

    def describe(self) -> dict:
        """What a bring-up prints about the arm; backends add their own state (modes, stops)."""
        return {"name": self.name, "tcp_pose": [round(float(v), 5) for v in self.tcp_pose()],
                "moving": self.moving(), "fault": self.fault()}

    def close(self) -> None:  # noqa: B027 - a backend without a connection has nothing to release
        """Stop and release the connection."""

    def __enter__(self) -> Arm:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
