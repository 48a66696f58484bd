"""Lock-step mode: the world, the five fingertips and the control loop in one process, in simulated
time (faster than real time, and the same result every run under a seed).

Each tick: the world advances one camera period, every fingertip renders its frame from the world's
contact with its own twin and reads it with the node's own pipeline (``microtac_farm.node.reading.
read_frame``: process, SSIM, predict), and the control loop ticks on those readings.

``oracle=True`` skips the model and reads the world's true contact forces instead (the frames are
still rendered for SSIM when ``render=True``): a way to test the plant and the controllers apart
from the model's errors, and said so in every reading's ``problem``-free ``source`` tag.

Example::

    api = WorldAPI(World(WorldParams()))
    tips = LockstepFingertips(api, oracle=True)
    rig = LockstepRig(api, tips, controller)
    rig.run(5.0)
"""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from control_pc.control.loop import Controller, ControlLoop, LoopConfig, TickRecord
from control_pc.farm.reading import Reading
from control_pc.hardware.mock import MockArm, MockHand
from microtac_farm import FINGERS, resources
from microtac_farm.common.errors import StaleReadingError
from microtac_farm.node.config import ProcessingConfig, SensorConfig, load_sensor_config
from microtac_farm.node.processing.ssim import SSIMReference
from microtac_farm.node.reading import process, read_frame
from microtac_farm.sim.twin.geometry import make_sensor_params
from microtac_farm.sim.twin.sensor import TwinSensor
from microtac_farm.sim.world.api import WorldAPI


class _Fingertip:
    def __init__(self, finger: str, config: Optional[SensorConfig], seed: int, render: bool, oracle: bool,
                 processing: Optional[ProcessingConfig] = None):
        from microtac_farm.node.sensor import VirtualSensor

        self.finger = finger
        self.twin = TwinSensor(make_sensor_params(finger, seed)) if render else None
        self.sensor = None
        self.processing = processing or (config.processing if config else ProcessingConfig())
        if config is not None and not oracle and config.model is not None:
            self.sensor = VirtualSensor(config, source=_NoSource())
            self.processing = config.processing
        self.ssim = None
        if self.twin is not None:
            # as a node takes it: one (noisy) frame out of contact
            reference = self.twin.reference_frame(add_noise=True)
            self.ssim = SSIMReference(process(finger, reference, self.processing))
        self.alive = True
        self.latest: Optional[Reading] = None
        self.pending: deque = deque()  # readings captured but not yet delivered (latency_ticks)
        self.index = 0
        self.processed: Optional[np.ndarray] = None  # the newest processed frame (the live view's)


class _NoSource:
    """Lock-step fingertips are fed frames directly; the sensor's own source is never started."""

    def start(self) -> None: ...

    def close(self) -> None: ...


def sensor_configs(folder: Optional[Path] = None) -> dict:
    """The five fingertips' sensor configs in ``folder`` (default the data root's ``configs/sensors``)."""
    folder = Path(folder) if folder is not None else resources.data_path("configs", "sensors")
    return {f: load_sensor_config(folder / f"{f}.yaml") for f in FINGERS}


class LockstepFingertips:
    """The farm's ``latest(finger, max_age_s)`` for in-process fingertips on the simulated clock."""

    def __init__(self, api: WorldAPI, configs: Optional[dict] = None, oracle: bool = False,
                 render: bool = True, seed: int = 0, processing: Optional[ProcessingConfig] = None,
                 latency_ticks: int = 0, oracle_noise_n: float = 0.0, shear_scale: float = 1.0):
        """``latency_ticks``: a reading reaches the loop that many ticks after its frame was taken
        (0: at once, the ideal; 1: one camera frame, as a node's capture, processing and reply take
        on a loaded machine, about 16 ms at p50 in the embedded default).

        ``oracle_noise_n`` (with ``oracle``): white noise of this sd (N) on each true force of each
        fingertip, independent from frame to frame: a sensor as accurate as the world but this noisy,
        to ask how quiet a fingertip must be for the controller (the models' is 0.5-1.2 mN in Fy).

        ``shear_scale``: every reading's shear (``fx_n``, ``fy_n``, the model's or the oracle's) times
        this, a fingertip that reads that share of the shear it reports (the shipped models read
        0.75-0.8 of a light grasp's true shear; with the oracle the scale is the read / true)."""
        if not oracle and configs is None:
            configs = sensor_configs()
        if int(latency_ticks) != latency_ticks or latency_ticks < 0:
            raise ValueError(f"latency_ticks must be a whole number >= 0, got {latency_ticks!r}")
        if not (oracle_noise_n >= 0.0 and np.isfinite(oracle_noise_n)):
            raise ValueError(f"oracle_noise_n must be >= 0 N, got {oracle_noise_n!r}")
        if oracle_noise_n > 0 and not oracle:
            raise ValueError("oracle_noise_n is noise on the true forces: it needs oracle=True")
        if not render and not oracle and any(c is not None and c.model is not None
                                             for c in (configs or {}).values()):
            raise ValueError("render=False leaves the fingertips' models no frames:"
                             " render, or use oracle=True")
        if not (np.isfinite(shear_scale) and 0.0 < shear_scale <= 2.0):
            raise ValueError(f"shear_scale must be in (0, 2], got {shear_scale!r}")
        self.shear_scale = float(shear_scale)
        self.oracle_noise_n = float(oracle_noise_n)
        self._noise_rng = np.random.default_rng([int(seed), 11])
        self.latency_ticks = int(latency_ticks)
        self.api, self.oracle = api, oracle
        self.render = render  # False: skip rendering (no SSIM); with a model that needs frames, keep it
        self.tips = {f: _Fingertip(f, (configs or {}).get(f), seed, render, oracle, processing)
                     for f in FINGERS}
        self.now_s = 0.0

    def capture(self, time_s: float) -> None:
        self.now_s = time_s
        for f, tip in self.tips.items():
            if not tip.alive:
                continue
            contact = self.api.world.contact(f)
            ssim = pred = None
            predictor = None if tip.sensor is None else tip.sensor.predictor
            if tip.twin is not None and (self.render or predictor is not None):
                frame = tip.twin.render_contact(contact, add_noise=True)
                out = read_frame(f, frame, tip.processing, tip.ssim, predictor)
                ssim, pred = out.ssim, out.predictions
                tip.processed = out.processed
            if self.oracle:
                pred = {"z_mm": contact.pose.z_mm, "alpha_deg": contact.pose.alpha_deg,
                        "beta_deg": contact.pose.beta_deg, "fx_n": contact.fx_n, "fy_n": contact.fy_n,
                        "fz_n": contact.fz_n}
                if self.oracle_noise_n > 0:
                    for key, noise in zip(("fx_n", "fy_n", "fz_n"),
                                          self._noise_rng.normal(0.0, self.oracle_noise_n, 3)):
                        pred[key] += float(noise)
            if pred is not None and self.shear_scale != 1.0:
                k = self.shear_scale
                pred = {**pred, "fx_n": pred["fx_n"] * k, "fy_n": pred["fy_n"] * k}
            tip.index += 1
            tip.pending.append(Reading(f, tip.index, time_s, time_s, 0.0, ssim,
                                       None if pred is None else {k: float(v) for k, v in pred.items()}))
            while len(tip.pending) > self.latency_ticks:
                tip.latest = tip.pending.popleft()

    def capture_references(self) -> None:
        """Each fingertip takes a (noisy) frame out of contact as its reference, as a node does."""
        for tip in self.tips.values():
            if tip.twin is not None:
                frame = tip.twin.reference_frame(add_noise=True)
                processed = process(tip.finger, frame, tip.processing)
                tip.ssim = SSIMReference(processed)
                if tip.sensor is not None and tip.sensor.predictor is not None:
                    tip.sensor.predictor.set_reference(processed)

    def image(self, finger: str) -> Optional[tuple]:
        """``(frame_index, processed frame)`` of the fingertip's newest rendered frame, or None."""
        tip = self.tips[finger]
        processed = tip.processed
        return None if processed is None else (tip.index, processed)

    def kill(self, finger: str) -> None:
        """Fault injection: the fingertip stops delivering (its node died, and the frames it had taken
        but not yet sent die with it)."""
        self.tips[finger].alive = False
        self.tips[finger].pending.clear()

    def revive(self, finger: str) -> None:
        self.tips[finger].alive = True

    def latest(self, finger: str, max_age_s: Optional[float] = None) -> Reading:
        r = self.tips[finger].latest
        if r is None:
            raise StaleReadingError(f"sensor '{finger}' (lock-step): no reading yet")
        age = self.now_s - r.capture_time_s
        if max_age_s is not None and age > max_age_s + 1e-9:
            raise StaleReadingError(f"sensor '{finger}' (lock-step): newest reading is {age * 1e3:.0f} ms old"
                                    f" (limit {max_age_s * 1e3:.0f} ms)")
        return r


class LockstepRig:
    """World + fingertips + mock hand and arm + control loop, stepped together in simulated time."""

    def __init__(self, api: WorldAPI, fingertips: LockstepFingertips, controller: Controller,
                 config: Optional[LoopConfig] = None, on_tick: Optional[Callable[[TickRecord], None]] = None):
        self.api, self.fingertips = api, fingertips
        self.hand, self.arm = MockHand(api), MockArm(api)
        self.config = config or LoopConfig()
        self.dt_s = 1.0 / self.config.rate_hz
        self.loop = ControlLoop(fingertips, self.hand, self.arm, controller, self.config, on_tick,
                                clock=lambda: self.api.world.time_s)
        self.records: list[TickRecord] = []

    def step(self) -> TickRecord:
        self.api.advance(self.dt_s)
        t = self.api.world.time_s
        self.fingertips.capture(t)
        record = self.loop.tick(t)
        self.records.append(record)
        return record

    def run(self, duration_s: float,
            until: Optional[Callable[[TickRecord], bool]] = None) -> list[TickRecord]:
        out = []
        for _ in range(int(round(duration_s / self.dt_s))):
            r = self.step()
            out.append(r)
            if until is not None and until(r):
                break
        return out


__all__ = ["LockstepFingertips", "LockstepRig", "sensor_configs"]
