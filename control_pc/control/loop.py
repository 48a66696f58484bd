"""The control loop: at the camera rate, read the farm cache, run the active controller, command
the hand and the arm, record the tick.

Each tick reads every fingertip's newest reading and refuses any older than
``max_reading_age_s``: then the hand holds its position, the arm stops and the event is logged (a
fingertip that died mid-grasp must not be read as "no force"). One ``CycleTimer`` paces the
threaded loop and records period, jitter and overruns. In lock-step (simulated time) the caller
calls ``tick(now_s)`` itself after advancing the world.

A controller is any object with ``step(inputs: TickInputs) -> Command`` (see
``control_pc.control.adapters`` for the paper's controllers).

Example::

    loop = ControlLoop(farm, hand, arm, controller, LoopConfig(rate_hz=60))
    loop.start(); ...; loop.stop()
    loop.timer.stats()  # period and jitter p50/p99
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Protocol

import numpy as np

from control_pc.farm.reading import Reading
from control_pc.hardware.base import Arm, Hand, HardwareError
from microtac_farm import FINGERS
from microtac_farm.errors import StaleReadingError
from microtac_farm.timing import CycleTimer

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = 60.0
    max_reading_age_s: float = 0.1  # older readings are refused (hold the hand, stop the arm)
    fingers: tuple = FINGERS
    arm_acceleration: float = 0.5  # m/s^2 for speedL

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        if not self.max_reading_age_s > 0:
            raise ValueError(f"max_reading_age_s must be positive, got {self.max_reading_age_s}")


@dataclass
class TickInputs:
    time_s: float
    readings: dict  # finger -> Reading
    hand_position_ticks: int
    arm_pose: Optional[np.ndarray]  # [x, y, z, rx, ry, rz] (m, rotation vector)


@dataclass
class Command:
    hand_position_ticks: Optional[float] = None  # None: leave the hand where it is
    arm_velocity: Optional[np.ndarray] = None  # base frame [vx, vy, vz, wx, wy, wz]; None: no arm command
    record: dict = field(default_factory=dict)  # what the controller computed, for the tick log
    done: bool = False  # the controller has finished (e.g. the gentle grasp is established)


class Controller(Protocol):
    def step(self, inputs: TickInputs) -> Command: ...


class ReadingSource(Protocol):
    def latest(self, finger: str, max_age_s: Optional[float] = None) -> Reading: ...


@dataclass
class TickRecord:
    time_s: float
    stale: str  # '' or why the readings were refused
    inputs: Optional[TickInputs]
    command: Optional[Command]
    sent_hand_ticks: Optional[int]
    compute_ms: float


class ControlLoop:
    def __init__(self, readings: ReadingSource, hand: Hand, arm: Optional[Arm], controller: Controller,
                 config: Optional[LoopConfig] = None, on_tick: Optional[Callable[[TickRecord], None]] = None,
                 clock: Callable[[], float] = time.monotonic):
        self.readings, self.hand, self.arm = readings, hand, arm
        self.controller = controller
        self.config = config or LoopConfig()
        self.on_tick = on_tick
        self.clock = clock
        self.timer = CycleTimer(1.0 / self.config.rate_hz)
        self.stale_events: list[tuple[float, str]] = []
        self.ticks = 0
        self.done = threading.Event()
        self.error: Optional[BaseException] = None
        self._was_stale = False
        self._halt = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._lock = threading.Lock()

    def set_controller(self, controller: Controller) -> None:
        """From the next tick on, ``controller`` runs; a tick under way finishes first, commands and all."""
        with self._lock:
            self.controller = controller
            self.done.clear()

    # ---- one tick ---------------------------------------------------------------------------
    def _read(self, now_s: float) -> tuple[dict, str]:
        out, problems = {}, []
        for f in self.config.fingers:
            try:
                out[f] = self.readings.latest(f, self.config.max_reading_age_s)
            except StaleReadingError as exc:
                problems.append(str(exc))
        return out, "; ".join(problems)

    def _hold(self, why: str, now_s: float) -> None:
        if not self._was_stale:
            log.warning("readings refused at t=%.3f s: %s; holding the hand, stopping the arm", now_s, why)
            self.stale_events.append((now_s, why))
        self._was_stale = True
        if self.arm is not None:
            try:
                self.arm.stop()
            except HardwareError as exc:
                log.error("arm stop failed: %s", exc)

    def tick(self, now_s: Optional[float] = None) -> TickRecord:
        now_s = self.clock() if now_s is None else now_s
        t0 = time.perf_counter()
        readings, stale = self._read(now_s)
        inputs = command = None
        sent = None
        if stale:
            self._hold(stale, now_s)
        else:
            if self._was_stale:
                log.info("readings fresh again at t=%.3f s; control resumes", now_s)
                self._was_stale = False
            pose = self.arm.tcp_pose() if self.arm is not None else None
            inputs = TickInputs(now_s, readings, self.hand.position_ticks(), pose)
            # the lock spans the step and its commands: once set_controller returns, no command of
            # the controller it replaced is still on its way to the hand or the arm
            with self._lock:
                command = self.controller.step(inputs)
                if command.hand_position_ticks is not None:
                    sent = self.hand.set_position(command.hand_position_ticks)
                if command.arm_velocity is not None and self.arm is not None:
                    self.arm.speed_l(command.arm_velocity, self.config.arm_acceleration)
                if command.done:
                    self.done.set()
        self.ticks += 1
        record = TickRecord(now_s, stale, inputs, command, sent, (time.perf_counter() - t0) * 1e3)
        if self.on_tick is not None:
            self.on_tick(record)
        return record

    # ---- threaded ---------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._halt.is_set():
                self.timer.wait()
                self.tick()
        except Exception as exc:  # noqa: BLE001 - whatever stops the loop must stop the arm and be told
            self.error = exc
            log.error("control loop stopped: %s: %s", type(exc).__name__, exc)
            if self.arm is not None:
                try:
                    self.arm.stop()
                except HardwareError:
                    pass
        finally:
            self.done.set()

    def start(self) -> ControlLoop:
        self._thread = threading.Thread(target=self._run, name="control-loop", daemon=True)
        self._thread.start()
        return self

    def halt(self) -> None:
        """Ask the threaded loop to stop after the tick under way, without waiting (``stop`` waits)."""
        self._halt.set()

    def stop(self) -> None:
        self._halt.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.arm is not None:
            try:
                self.arm.stop()
            except HardwareError as exc:
                log.error("arm stop failed: %s", exc)
