"""A simulated collection rig backed by the digital twin, in simulated time (nothing sleeps).

The arm records its moves as a piecewise-linear trajectory of the sensor's pose over the surface;
the FT sensor and the camera sample that trajectory lazily, each on its own clock
(``device = offset + host (1 + rate error)``):

- FT (ATI Mini40 class): 1 kHz, forces from ``solve_contact`` at each sample's pose, white noise,
  a random-walk drift, an unknown bias that ``tare()`` removes from the last ``tare_window_s``;
- camera: 60 Hz, each frame stamped ``latency_s`` (plus a small unknown jitter) after its
  exposure; only the frames that are read are rendered (about 1.3 ms each).

``prepare(index)`` moves the clock to ``index * slot_s`` and restarts every noise process from
``(seed, index)``, so sample k comes out the same whether or not a run was interrupted before it.

Example::

    rig = make_simulated_rig("index", seed=1)   # a Rig: arm, ft, camera, streaming
    rig.prepare(1)
    rig.arm.move_to(ArmPose(z_mm=2.0), speed_mm_s=10.0, angular_speed_deg_s=100.0)
    rig.ft.samples_since(-1e9).shape            # (N, 4): t_s (FT clock), fx, fy, fz
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass
from typing import Optional

import numpy as np

from microtac_farm.sim.collection.interfaces import (
    ArmPose,
    Clock,
    CollectionArm,
    CollectionError,
    ForceTorqueSensor,
    FrameStamp,
    Rig,
    TactileCamera,
)
from microtac_farm.sim.twin import ContactPose, TwinSensor, make_sensor_params, solve_contact
from microtac_farm.sim.twin.sensor import CameraNoise

_GOLDEN = 0.6180339887498949


@dataclass(frozen=True)
class FTStreamParams:
    rate_hz: float = 1000.0
    noise_n: float = 0.03  # white noise per sample, per axis
    drift_n_per_sqrt_s: float = 0.02  # random-walk drift
    bias_n: float = 0.5  # scale of the untared offset at the start of each sample
    clock_offset_s: float = 1234.5
    rate_error_ppm: float = 40.0
    clock_read_jitter_s: float = 5e-5
    tare_window_s: float = 0.05


@dataclass(frozen=True)
class CameraStreamParams:
    rate_hz: float = 60.0
    clock_offset_s: float = -321.0
    rate_error_ppm: float = -25.0
    latency_s: float = 0.035  # known (calibrated) exposure-to-stamp latency
    latency_jitter_s: float = 0.001  # the unknown part
    clock_read_jitter_s: float = 5e-5
    buffer_s: float = 2.0  # frames older than this are gone (a driver's ring buffer)
    noise_std: float = 2.0
    noise_frames: int = 8


DEFAULT_FT, DEFAULT_CAMERA = FTStreamParams(), CameraStreamParams()


class SimClock(Clock):
    """Simulated host time: ``sleep`` advances it."""

    def __init__(self, t_s: float = 0.0):
        self.t_s = float(t_s)

    def now(self) -> float:
        return self.t_s

    def sleep(self, seconds: float) -> None:
        self.t_s += max(0.0, float(seconds))


class Trajectory:
    """The sensor's pose over host time: linear between knots, held after the last one."""

    def __init__(self, pose: ArmPose, t_s: float = 0.0):
        self.times = [t_s]
        self.poses = [pose.as_array()]

    def add(self, t_s: float, pose: np.ndarray) -> None:
        if t_s < self.times[-1]:
            raise CollectionError(f"trajectory knot at {t_s} s precedes the last one at {self.times[-1]} s")
        self.times.append(float(t_s))
        self.poses.append(np.asarray(pose, dtype=float))

    def pose_at(self, t_s: np.ndarray) -> np.ndarray:
        """(N,) host times -> (N, 5) poses [z, alpha, beta, x, y]."""
        times, poses = np.asarray(self.times), np.asarray(self.poses)
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        return np.stack([np.interp(t, times, poses[:, j]) for j in range(5)], axis=1)

    def trim(self, before_s: float) -> None:
        """Forget knots that no query can need (all but the last before ``before_s``)."""
        keep = max(0, int(np.searchsorted(self.times, before_s)) - 1)
        del self.times[:keep], self.poses[:keep]


class _DeviceClock:
    def __init__(self, clock: SimClock, offset_s: float, rate_error_ppm: float):
        self.host, self.offset, self.rate = clock, offset_s, 1.0 + rate_error_ppm * 1e-6

    def device(self, host_s):
        return self.offset + np.asarray(host_s) * self.rate

    def host_of(self, device_s):
        return (np.asarray(device_s) - self.offset) / self.rate


class SimulatedArm(CollectionArm):
    def __init__(self, rig: SimulatedRig):
        self._rig = rig

    @property
    def clock(self) -> Clock:
        return self._rig.clock

    def move_to(self, pose: ArmPose, speed_mm_s: float, angular_speed_deg_s: float) -> None:
        now, traj = self._rig.clock.now(), self._rig.trajectory
        start, target = traj.pose_at(now)[0], pose.as_array()
        delta = target - start
        duration = max(float(np.linalg.norm(delta[[0, 3, 4]])) / speed_mm_s,
                       float(np.linalg.norm(delta[1:3])) / angular_speed_deg_s)
        traj.add(now, start)
        traj.add(now + duration, target)
        self._rig.clock.sleep(duration)

    def pose(self) -> ArmPose:
        return ArmPose(*self._rig.trajectory.pose_at(self._rig.clock.now())[0].tolist())


class SimulatedFT(ForceTorqueSensor):
    def __init__(self, rig: SimulatedRig, params: FTStreamParams):
        self._rig, self.params, self.rate_hz = rig, params, params.rate_hz
        self._clock = _DeviceClock(rig.clock, params.clock_offset_s, params.rate_error_ppm)
        self.restart(np.random.default_rng(0))
        self._running = False

    def restart(self, rng: np.random.Generator) -> None:
        """Drop the buffer and start the noise processes afresh (simulation only)."""
        self._rng = rng
        self._bias = rng.normal(0.0, self.params.bias_n, 3)
        self._tare = np.zeros(3)
        self._next_k = int(np.ceil(self._clock.device(self._rig.clock.now()) * self.rate_hz))
        self._t = np.empty(0)
        self._raw = np.empty((0, 3))

    def start(self) -> None:
        self._running = True

    def stop(self) -> None:
        self._running = False

    def clock(self) -> float:
        return float(self._clock.device(self._rig.clock.now())
                     + self._rng.normal(0.0, self.params.clock_read_jitter_s))

    def _generate(self) -> None:
        if not self._running:
            raise CollectionError("simulated FT sensor is not streaming: call start() first")
        k_end = int(np.floor(self._clock.device(self._rig.clock.now()) * self.rate_hz))
        if k_end < self._next_k:
            return
        t_dev = np.arange(self._next_k, k_end + 1) / self.rate_hz
        self._next_k = k_end + 1
        forces = self._rig.forces_at(self._clock.host_of(t_dev))
        p, n = self.params, t_dev.shape[0]
        steps = self._rng.normal(0.0, p.drift_n_per_sqrt_s * np.sqrt(1.0 / self.rate_hz), (n, 3))
        drift = self._bias + np.cumsum(steps, axis=0)
        self._bias = drift[-1]
        raw = forces + drift + self._rng.normal(0.0, p.noise_n, (n, 3))
        keep = self._t >= t_dev[0] - 5.0  # a few seconds of history is plenty for one tap
        self._t = np.concatenate([self._t[keep], t_dev])
        self._raw = np.concatenate([self._raw[keep], raw])

    def tare(self) -> None:
        self._generate()
        if not self._t.size:
            raise CollectionError("simulated FT sensor has no samples to tare on yet")
        recent = self._t > self._t[-1] - self.params.tare_window_s
        self._tare = self._raw[recent].mean(axis=0)

    def samples_since(self, t_s: float) -> np.ndarray:
        self._generate()
        sel = self._t > t_s
        return np.column_stack([self._t[sel], self._raw[sel] - self._tare])


class SimulatedCamera(TactileCamera):
    def __init__(self, rig: SimulatedRig, params: CameraStreamParams, seed: int):
        self._rig, self.params = rig, params
        self.rate_hz, self.latency_s = params.rate_hz, params.latency_s
        self._clock = _DeviceClock(rig.clock, params.clock_offset_s, params.rate_error_ppm)
        self._noise = CameraNoise(rig.twin.background.shape, params.noise_std, [seed, 7], params.noise_frames)
        self._rng = np.random.default_rng(0)
        self.renders = 0
        self._running = False

    def start(self) -> None:
        self._running = True

    def stop(self) -> None:
        self._running = False

    def restart(self, rng: np.random.Generator) -> None:
        self._rng = rng

    def clock(self) -> float:
        return float(self._clock.device(self._rig.clock.now())
                     + self._rng.normal(0.0, self.params.clock_read_jitter_s))

    def _stamp(self, k: np.ndarray) -> np.ndarray:
        jitter = ((k * _GOLDEN) % 1.0 - 0.5) * 2.0 * self.params.latency_jitter_s
        return k / self.rate_hz + self.latency_s + jitter

    def exposure_host_s(self, frame: FrameStamp) -> float:
        """The true host time of a frame's exposure (what the protocol must recover)."""
        return float(self._clock.host_of(frame.index / self.rate_hz))

    def frames_since(self, t_s: float) -> list[FrameStamp]:
        if not self._running:
            raise CollectionError("simulated camera is not streaming: call start() first")
        now = float(self._clock.device(self._rig.clock.now()))
        first = int(np.floor(max(t_s, now - self.params.buffer_s) * self.rate_hz)) - 2
        k = np.arange(first, int(np.floor(now * self.rate_hz)) + 1)
        stamps = self._stamp(k)
        sel = (stamps > t_s) & (stamps <= now) & (k / self.rate_hz >= now - self.params.buffer_s)
        return [FrameStamp(int(i), float(s)) for i, s in zip(k[sel], stamps[sel])]

    def read(self, frame: FrameStamp) -> np.ndarray:
        now = float(self._clock.device(self._rig.clock.now()))
        exposure = frame.index / self.rate_hz
        if not now - self.params.buffer_s <= exposure <= now:
            raise CollectionError(f"camera frame {frame.index} is not in the {self.params.buffer_s} s "
                                  "buffer: read frames soon after they arrive")
        contact = self._rig.contact_at(self.exposure_host_s(frame))
        image = self._rig.twin.render_contact(contact, add_noise=False)
        self.renders += 1
        if self._noise:
            image = self._noise.add_at(image, frame.index)
        return image


class SimulatedRig:
    """Arm, FT sensor and camera sharing one simulated world (the twin of ``finger``)."""

    def __init__(self, finger: str, seed: int = 0, ft: FTStreamParams = DEFAULT_FT,
                 camera: CameraStreamParams = DEFAULT_CAMERA, sensor_seed: int = 0,
                 slot_s: float = 2.0):
        self.finger, self.seed, self.sensor_seed, self.slot_s = finger, seed, sensor_seed, slot_s
        self.twin = TwinSensor(make_sensor_params(finger, sensor_seed), noise_std=0.0)
        self.clock = SimClock()
        self.trajectory = Trajectory(ArmPose(z_mm=-5.0))
        self.arm = SimulatedArm(self)
        self.ft = SimulatedFT(self, ft)
        self.camera = SimulatedCamera(self, camera, seed)

    def prepare(self, index: int) -> None:
        """Start sample ``index`` at host time ``index * slot_s`` with noise seeded by (seed, index)."""
        target = index * self.slot_s
        if self.clock.now() > target:
            raise CollectionError(f"sample {index} starts at {target} s but the simulation is at "
                                  f"{self.clock.now():.3f} s: a tap took longer than slot_s {self.slot_s} s")
        self.clock.t_s = target
        self.trajectory.trim(target - 5.0)
        tag = zlib.crc32(self.finger.encode())  # each fingertip's rig has its own noise
        self.ft.restart(np.random.default_rng([self.seed, index, tag, 1]))
        self.camera.restart(np.random.default_rng([self.seed, index, tag, 2]))

    def forces_at(self, host_s: np.ndarray) -> np.ndarray:
        """True (N, 3) forces at host times, one ``solve_contact`` per distinct pose in contact."""
        poses = self.trajectory.pose_at(host_s)
        out = np.zeros((poses.shape[0], 3))
        touching = poses[:, 0] > 0
        if touching.any():
            unique, inverse = np.unique(poses[touching], axis=0, return_inverse=True)
            forces = np.array([solve_contact(ContactPose(*p), self.twin.contact_params).forces_n
                               for p in unique.tolist()])
            out[touching] = forces[inverse.reshape(-1)]
        return out

    def contact_at(self, host_s: float):
        return solve_contact(ContactPose(*self.trajectory.pose_at(host_s)[0].tolist()),
                             self.twin.contact_params)

    def truth_at(self, host_s: float) -> tuple[np.ndarray, bool]:
        contact = self.contact_at(host_s)
        return contact.forces_n, contact.slipping

    def description(self) -> dict:
        return rig_description(self.finger, self.ft.params, self.camera.params, self.sensor_seed, self.slot_s)

    def as_rig(self) -> Rig:
        return Rig(arm=self.arm, ft=self.ft, camera=self.camera, description=self.description(),
                   prepare=self.prepare, truth_at=self.truth_at)


def rig_description(finger: str, ft: FTStreamParams = DEFAULT_FT, camera: CameraStreamParams = DEFAULT_CAMERA,
                    sensor_seed: int = 0, slot_s: float = 2.0) -> dict:
    """What ``collect_params.json`` records about a simulated rig (pure)."""
    return {"type": "simulated", "sensor": finger, "sensor_seed": sensor_seed,
            "ft": dataclasses.asdict(ft), "camera": dataclasses.asdict(camera), "slot_s": slot_s}


def make_simulated_rig(finger: str, seed: int, ft: Optional[FTStreamParams] = None,
                       camera: Optional[CameraStreamParams] = None) -> Rig:
    """The simulated rig for ``finger``, ready to stream."""
    sim = SimulatedRig(finger, seed, ft or FTStreamParams(), camera or CameraStreamParams())
    rig = sim.as_rig()
    rig.ft.start()
    rig.camera.start()
    return rig
