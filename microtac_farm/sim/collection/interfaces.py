"""The devices the data-collection protocol drives, as small abstract interfaces.

The protocol (``collection.protocol``) is written against these, so a real rig (a UR5 through
ur_rtde, an ATI Mini40 through its NetFT/DAQ stream, the microTac's USB camera) and the simulated
rig (``collection.simulated``, backed by the digital twin) run the same code. Every device keeps
its own clock; ``clock()`` reads it *now*, so the host can pair a host time with a device time
(``ClockSync``) and map the device's timestamps to the host's clock.

Example::

    sync = ClockSync(host_s=(10.0, 12.0), device_s=(110.0, 112.0002))
    round(sync.to_host(111.0001), 6)     # 11.0
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Optional

import numpy as np

from microtac_farm.common.errors import FarmError


class CollectionError(FarmError):
    """The collection rig or protocol failed (no frame to pair, a device stopped, ...)."""


@dataclass(frozen=True)
class ArmPose:
    """The sensor's pose relative to the force-sensitive surface, as the paper labels it.

    ``z_mm`` is the depth past first touch (negative: above the surface), ``alpha_deg`` and
    ``beta_deg`` the surface's tilt about the sensor's x and y axes, ``x_mm``/``y_mm`` the shear.
    """

    z_mm: float = 0.0
    alpha_deg: float = 0.0
    beta_deg: float = 0.0
    x_mm: float = 0.0
    y_mm: float = 0.0

    def as_array(self) -> np.ndarray:
        """``[z, alpha, beta, x, y]``."""
        return np.array([self.z_mm, self.alpha_deg, self.beta_deg, self.x_mm, self.y_mm])


class Clock(ABC):
    """The host's clock: the arm's, and the one every timestamp is mapped to."""

    @abstractmethod
    def now(self) -> float:
        """Seconds on the host clock."""

    @abstractmethod
    def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` (a simulated clock just advances)."""


class CollectionArm(ABC):
    """The robot arm that carries the sensor over the surface."""

    @property
    @abstractmethod
    def clock(self) -> Clock:
        """The host clock the arm's motions are timed on."""

    @abstractmethod
    def move_to(self, pose: ArmPose, speed_mm_s: float, angular_speed_deg_s: float) -> None:
        """Move linearly to ``pose`` and return when the move is done."""

    @abstractmethod
    def pose(self) -> ArmPose:
        """The sensor's current pose relative to the surface."""


class Stream(ABC):
    """A device that streams timestamped data on its own clock."""

    rate_hz: float

    @abstractmethod
    def start(self) -> None:
        """Start streaming."""

    @abstractmethod
    def stop(self) -> None:
        """Stop streaming."""

    @abstractmethod
    def clock(self) -> float:
        """The device's own clock, read now (seconds)."""


class ForceTorqueSensor(Stream):
    """The FT sensor under the surface: a stream of timestamped force samples."""

    @abstractmethod
    def tare(self) -> None:
        """Zero the force reading (call it with nothing touching the surface)."""

    @abstractmethod
    def samples_since(self, t_s: float) -> np.ndarray:
        """Samples stamped after ``t_s`` (sensor clock): an (N, 4) array of (t_s, fx, fy, fz) in s, N."""


@dataclass(frozen=True)
class FrameStamp:
    """A camera frame's identity and its timestamp on the camera's clock (not its pixels)."""

    index: int
    t_s: float


class TactileCamera(Stream):
    """The microTac's internal camera: a stream of timestamped frames."""

    latency_s: float  # known (calibrated) time from exposure to timestamp

    @abstractmethod
    def frames_since(self, t_s: float) -> list[FrameStamp]:
        """Frames stamped after ``t_s`` (camera clock), oldest first; cheap (no pixels)."""

    @abstractmethod
    def read(self, frame: FrameStamp) -> np.ndarray:
        """The pixels of a recent frame (1280x720 uint8, grey or BGR)."""


@dataclass(frozen=True)
class ClockSync:
    """A linear map from a device's clock to the host's, from two (host, device) readings.

    Two readings taken around a tap correct both the offset and the rate error of the device's
    clock over that tap (a crystal's tens of ppm are microseconds over a tap).
    """

    host_s: Sequence[float]
    device_s: Sequence[float]

    def __post_init__(self) -> None:
        if len(self.host_s) != 2 or len(self.device_s) != 2 or self.device_s[1] == self.device_s[0]:
            raise CollectionError(f"ClockSync needs two distinct (host, device) readings, got "
                                  f"{self.host_s}, {self.device_s}")

    @property
    def rate(self) -> float:
        """Host seconds per device second."""
        return (self.host_s[1] - self.host_s[0]) / (self.device_s[1] - self.device_s[0])

    def to_host(self, device_t: float | np.ndarray) -> float | np.ndarray:
        """Map device timestamps to the host clock."""
        return self.host_s[0] + (np.asarray(device_t) - self.device_s[0]) * self.rate

    @classmethod
    def read(cls, clock: Clock, device_clock, before: tuple[float, float]) -> ClockSync:
        """Close a sync opened with ``before = (clock.now(), device_clock())`` by reading both again."""
        return cls(host_s=(before[0], clock.now()), device_s=(before[1], device_clock()))


@dataclass
class Rig:
    """The three devices of a collection rig, plus what only a simulation can offer.

    ``prepare(index)`` is called before sample ``index`` (a simulation restarts its noise there, so
    sample k is the same whether or not a run was interrupted before it); ``truth_at(t_host)``
    returns the true (fx, fy, fz) in N and whether the contact slips, at a host time.
    ``description`` is recorded in ``collect_params.json``.
    """

    arm: CollectionArm
    ft: ForceTorqueSensor
    camera: TactileCamera
    description: dict
    prepare: Optional[Callable[[int], None]] = None
    truth_at: Optional[Callable[[float], tuple[np.ndarray, bool]]] = None
