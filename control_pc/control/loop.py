"""The control loop: at the camera rate, read the farm cache, run the active controller, command
the hand and the arm, record the tick.

Each tick reads every fingertip's newest reading and refuses any older than
``max_reading_age_s`` (a fingertip that died mid-grasp must not be read as "no force"). With at
least ``min_fresh_fingers`` fresh (4 of 5 by default) the controller runs on those alone (the
adapters scale the grasp frame to five, ``GraspFrameTracker``) and the tick names the fingers left
out; with fewer the hand holds its position, the arm stops and the event is logged. Each finger's
drop-out and return is logged once and kept in ``finger_events``. One ``CycleTimer`` paces the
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
from microtac_farm.common.errors import StaleReadingError
from microtac_farm.common.timing import CycleTimer

log = logging.getLogger(__name__)

PERIOD_HISTORY = 1 << 19  # the loop's periods kept for its period and jitter statistics


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = 60.0
    max_reading_age_s: float = 0.1  # older readings are refused (hold the hand, stop the arm)
    fingers: tuple = FINGERS
    arm_acceleration: float = 0.5  # m/s^2 for speedL
    # control goes on with this many fresh fingertips (the others left out); with fewer it holds
    min_fresh_fingers: int = 4

    def __post_init__(self) -> None:
        if not 1 <= int(self.min_fresh_fingers) <= len(self.fingers):
            raise ValueError(f"min_fresh_fingers must be in 1..{len(self.fingers)} (the fingers read),"
                             f" got {self.min_fresh_fingers}")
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
    fingers_expected: tuple = FINGERS  # the loop's fingers; ``readings`` holds the fresh ones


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
    missing: dict = field(default_factory=dict)  # finger -> why its reading was left out this tick


class ControlLoop:
    def __init__(self, readings: ReadingSource, hand: Hand, arm: Optional[Arm], controller: Controller,
                 config: Optional[LoopConfig] = None, on_tick: Optional[Callable[[TickRecord], None]] = None,
                 clock: Callable[[], float] = time.monotonic):
        self.readings, self.hand, self.arm = readings, hand, arm
        self.controller = controller
        self.config = config or LoopConfig()
        self.on_tick = on_tick
        self.clock = clock
        # every period of a run for its summary, up to 2.4 h at 60 Hz (the default 2048 is 34 s)
        self.timer = CycleTimer(1.0 / self.config.rate_hz, history=PERIOD_HISTORY)
        self.stale_events: list[tuple[float, str]] = []
        # (time_s, finger, "out" or "back", why): each fingertip's drop-out and return
        self.finger_events: list[tuple[float, str, str, str]] = []
        self._missing: dict = {}
        self._seen: set = set()  # the fingers that have had a fresh reading
        self.ticks = 0
        self._ticks_logged = 0  # ticks whose on_tick has returned (``wait_tick``)
        self._ticked = threading.Condition()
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
    def _read(self, now_s: float) -> tuple[dict, dict]:
        out, missing = {}, {}
        for f in self.config.fingers:
            try:
                out[f] = self.readings.latest(f, self.config.max_reading_age_s)
            except StaleReadingError as exc:
                missing[f] = str(exc)
        for f, why in missing.items():  # a finger that never had a reading (start-up) is no event
            if f not in self._missing and f in self._seen:
                log.warning("finger '%s' left out at t=%.3f s: %s", f, now_s, why)
                self.finger_events.append((now_s, f, "out", why))
        for f in self._missing:
            if f not in missing and f in self._seen:
                log.info("finger '%s' fresh again at t=%.3f s", f, now_s)
                self.finger_events.append((now_s, f, "back", ""))
        self._seen.update(out)
        self._missing = missing
        return out, missing

    def _hold(self, why: str, now_s: float) -> None:
        if not self._was_stale:
            # before any fingertip's first reading the loop is starting, not losing its sensors
            log.log(logging.WARNING if self._seen else logging.DEBUG,
                    "readings refused at t=%.3f s: %s; holding the hand, stopping the arm", now_s, why)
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
        readings, missing = self._read(now_s)
        stale = ""
        if len(readings) < self.config.min_fresh_fingers:
            stale = (f"{len(readings)} of {len(self.config.fingers)} fingertips fresh (control needs"
                     f" {self.config.min_fresh_fingers}): " + "; ".join(missing.values()))
        inputs = command = None
        sent = None
        if stale:
            self._hold(stale, now_s)
        else:
            if self._was_stale:
                log.info("readings fresh again at t=%.3f s; control resumes", now_s)
                self._was_stale = False
            pose = self.arm.tcp_pose() if self.arm is not None else None
            inputs = TickInputs(now_s, readings, self.hand.position_ticks(), pose, tuple(self.config.fingers))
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
        record = TickRecord(now_s, stale, inputs, command, sent, (time.perf_counter() - t0) * 1e3, missing)
        if self.on_tick is not None:
            self.on_tick(record)
        with self._ticked:
            self._ticks_logged += 1
            self._ticked.notify_all()
        return record

    def wait_tick(self, after: int, timeout_s: float) -> int:
        """Block until more than ``after`` ticks have run (their ``on_tick`` included) or
        ``timeout_s`` has passed; returns the count. A procedure waiting on what the ticks log looks
        once a tick, when there is something new to see."""
        with self._ticked:
            self._ticked.wait_for(lambda: self._ticks_logged > after, timeout_s)
            return self._ticks_logged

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

    def resume(self) -> ControlLoop:
        """Start the threaded loop again after an error stopped it (a service it commands died and
        came back); a loop that is running is left as it is."""
        if self._thread is not None and self._thread.is_alive():
            return self
        log.info("control loop resumes after: %s", self.error)
        self.error = None
        self._halt.clear()
        self.done.clear()
        return self.start()

    def stop(self) -> None:
        self._halt.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.arm is not None:
            try:
                self.arm.stop()
            except HardwareError as exc:
                log.error("arm stop failed: %s", exc)
