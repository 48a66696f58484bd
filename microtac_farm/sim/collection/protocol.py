"""The paper's data-collection protocol: random poses, tap and shear, image and FT paired by time.

For each sample the sensor is brought above the surface at the sample's tilt (alpha, beta), the FT
sensor is tared, the sensor presses to depth z, shears to (x, y), dwells, and lifts. The tactile
frame is the first one exposed ``capture_delay_s`` after the shear ends; its force label is the
filtered FT signal (``filtering.filter_tap`` over the whole tap) interpolated at that frame's
exposure, both clocks mapped to the host's by readings taken around the tap (``ClockSync``). The
label is therefore the post-slip force, as in the paper.

Poses are uniform in the Table "pose and shear parameter ranges", except that z starts at 0.25 mm,
not 0: at z = 0 the dome only touches the surface, so the frame is the undeformed one, the force is
zero and a shear label names a motion that moved nothing. At 0.25 mm the twin presses with about
0.19 N (six times the FT noise) and still sticks for 0.4 mm of shear, and a real rig's surface
height, known to about 0.1 mm, can no longer leave the sensor in the air.

Example::

    from microtac_farm.sim.collection.simulated import make_simulated_rig
    rig = make_simulated_rig("index", seed=1)
    pose = draw_pose(seed=1, index=1)
    sample = collect_sample(rig, 1, pose)
    sample.labels()              # [z, alpha, beta, Fx, Fy, Fz]
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Optional

import numpy as np

from microtac_farm.common.errors import ConfigError
from microtac_farm.sim.collection.filtering import DEFAULT_FILTERS, FilterParams, filter_tap, interpolate_at
from microtac_farm.sim.collection.interfaces import ArmPose, ClockSync, CollectionError, FrameStamp, Rig

POSE_KEYS = ("z_mm", "alpha_deg", "beta_deg", "x_mm", "y_mm")


@dataclass(frozen=True)
class PoseRanges:
    """Uniform sampling ranges (mm, deg); z from 0.25 mm (see the module's docstring)."""

    z_mm: tuple[float, float] = (0.25, 4.0)
    alpha_deg: tuple[float, float] = (-20.0, 20.0)
    beta_deg: tuple[float, float] = (-20.0, 20.0)
    x_mm: tuple[float, float] = (-2.0, 2.0)
    y_mm: tuple[float, float] = (-2.0, 2.0)

    def __post_init__(self) -> None:
        for key in POSE_KEYS:
            lo, hi = getattr(self, key)
            if not lo <= hi:
                raise ConfigError(f"pose range {key} [{lo}, {hi}] must have low <= high")
        if self.z_mm[0] <= 0:
            raise ConfigError(f"pose range z_mm starts at {self.z_mm[0]}: it must be > 0 so every sample "
                              "touches the surface (e.g. 0.25 mm)")


@dataclass(frozen=True)
class TapParams:
    """The tap-and-shear movement (mm, s)."""

    approach_height_mm: float = 1.0  # above first touch, where the FT sensor is tared
    approach_s: float = 0.2
    press_s: float = 0.3
    shear_s: float = 0.4
    dwell_s: float = 0.25
    capture_delay_s: float = 0.1  # after the shear ends: the skin and the moving average settle
    lift_s: float = 0.2

    @property
    def duration_s(self) -> float:
        return self.approach_s + self.press_s + self.shear_s + self.dwell_s + self.lift_s


DEFAULT_RANGES, DEFAULT_TAP = PoseRanges(), TapParams()


def draw_pose(seed: int, index: int, ranges: PoseRanges = DEFAULT_RANGES) -> ArmPose:
    """The pose of sample ``index``: a function of (seed, index) only, so resuming changes nothing.

    >>> draw_pose(3, 7) == draw_pose(3, 7)
    True
    """
    rng = np.random.default_rng([int(seed), int(index)])
    return ArmPose(*(float(rng.uniform(*getattr(ranges, k))) for k in POSE_KEYS))


@dataclass
class Sample:
    """One collected sample: its pose, the measured (filtered) force and the paired frame."""

    index: int
    pose: ArmPose
    forces_n: np.ndarray  # (3,) fx, fy, fz
    image: np.ndarray  # the raw frame (1280x720)
    frame: FrameStamp
    frame_host_s: float  # the frame's exposure on the host clock
    true_forces_n: Optional[np.ndarray] = None  # simulation only
    slipped: Optional[bool] = None  # simulation only

    def labels(self) -> np.ndarray:
        """The CNN's targets ``[z, alpha, beta, Fx, Fy, Fz]`` (mm, deg, N)."""
        p = self.pose
        return np.array([p.z_mm, p.alpha_deg, p.beta_deg, *self.forces_n])


def _leg(rig: Rig, target: ArmPose, duration_s: float) -> None:
    """Move to ``target`` in exactly ``duration_s`` (speeds chosen for it, then wait out the rest)."""
    clock = rig.arm.clock
    end = clock.now() + duration_s
    delta = target.as_array() - rig.arm.pose().as_array()
    speed = max(float(np.linalg.norm(delta[[0, 3, 4]])) / duration_s, 1e-3)
    angular = max(float(np.linalg.norm(delta[1:3])) / duration_s, 1e-3)
    rig.arm.move_to(target, speed, angular)
    clock.sleep(end - clock.now())


def _frame_after(frames: list[FrameStamp], sync: ClockSync, latency_s: float,
                 t_host: float) -> Optional[FrameStamp]:
    for frame in frames:
        if sync.to_host(frame.t_s - latency_s) >= t_host:
            return frame
    return None


def collect_sample(rig: Rig, index: int, pose: ArmPose, tap: TapParams = DEFAULT_TAP,
                   filters: FilterParams = DEFAULT_FILTERS) -> Sample:
    """Run one tap and shear to ``pose`` and pair its frame with its filtered force."""
    clock, ft, camera = rig.arm.clock, rig.ft, rig.camera
    frame_wait = tap.capture_delay_s + camera.latency_s + 1.5 / camera.rate_hz
    if frame_wait >= tap.dwell_s:
        raise ConfigError(f"tap dwell_s {tap.dwell_s} s is too short to capture a frame "
                          f"{tap.capture_delay_s} s after the shear at {camera.latency_s} s latency: "
                          f"make it longer than {frame_wait:.3f} s")
    if rig.prepare is not None:
        rig.prepare(index)
    a, b = pose.alpha_deg, pose.beta_deg
    _leg(rig, ArmPose(-tap.approach_height_mm, a, b, 0.0, 0.0), tap.approach_s)
    ft.tare()
    ft_open, cam_open = (clock.now(), ft.clock()), (clock.now(), camera.clock())
    _leg(rig, ArmPose(pose.z_mm, a, b, 0.0, 0.0), tap.press_s)
    _leg(rig, pose, tap.shear_s)
    capture_at = clock.now() + tap.capture_delay_s
    clock.sleep(frame_wait)
    # pick and read the frame now, while it is fresh in the camera's buffer
    frames = camera.frames_since(cam_open[1])
    frame = _frame_after(frames, ClockSync.read(clock, camera.clock, cam_open), camera.latency_s, capture_at)
    if frame is None:
        raise CollectionError(f"sample {index}: no camera frame exposed after the shear "
                              f"({len(frames)} frames this tap); is the camera streaming?")
    image = camera.read(frame)
    clock.sleep(tap.dwell_s - frame_wait)
    _leg(rig, ArmPose(-tap.approach_height_mm, a, b, pose.x_mm, pose.y_mm), tap.lift_s)
    ft_sync = ClockSync.read(clock, ft.clock, ft_open)
    cam_sync = ClockSync.read(clock, camera.clock, cam_open)
    samples = ft.samples_since(ft_open[1])
    if samples.shape[0] < 10:
        raise CollectionError(f"sample {index}: the FT sensor sent {samples.shape[0]} samples this tap")
    frame_host = float(cam_sync.to_host(frame.t_s - camera.latency_s))
    ft_host = ft_sync.to_host(samples[:, 0])
    if not ft_host[0] <= frame_host <= ft_host[-1]:
        raise CollectionError(f"sample {index}: the frame at {frame_host:.4f} s (host) lies outside the FT "
                              f"samples [{ft_host[0]:.4f}, {ft_host[-1]:.4f}] s; check the clocks' offsets")
    forces = interpolate_at(frame_host, ft_host, filter_tap(samples[:, 1:4], ft.rate_hz, filters))
    truth, slipped = rig.truth_at(frame_host) if rig.truth_at is not None else (None, None)
    return Sample(index, pose, forces, image, frame, frame_host, truth, slipped)


def capture_reference(rig: Rig, tap: TapParams = DEFAULT_TAP) -> np.ndarray:
    """A no-contact frame (the lab's ``image_0.png``), taken clear of the surface."""
    if rig.prepare is not None:
        rig.prepare(0)
    clock, camera = rig.arm.clock, rig.camera
    _leg(rig, ArmPose(-3.0 * tap.approach_height_mm), tap.approach_s)
    since = camera.clock()
    clock.sleep(camera.latency_s + 2.5 / camera.rate_hz)
    frames = camera.frames_since(since)
    if not frames:
        raise CollectionError("no camera frame arrived for the reference image; is the camera streaming?")
    return camera.read(frames[-1])


def iter_samples(rig: Rig, seed: int, indices: Iterable[int], ranges: PoseRanges = DEFAULT_RANGES,
                 tap: TapParams = DEFAULT_TAP, filters: FilterParams = DEFAULT_FILTERS) -> Iterator[Sample]:
    """Collect the samples ``indices`` of the seeded sequence, one tap each."""
    for index in indices:
        yield collect_sample(rig, index, draw_pose(seed, index, ranges), tap, filters)
