"""The UR5 arm through ur_rtde (PyPI ``ur-rtde``: modules ``rtde_control`` and ``rtde_receive``).

ur_rtde is imported only when an arm is constructed without injected interfaces, so the rest of
the project (and the mock rig) imports without it; install it with ``pip install ur-rtde`` or
``pip install .[rig]``. Poses are ``[x, y, z, rx, ry, rz]`` in the base frame, metres and an
axis-angle rotation vector (not roll-pitch-yaw); ``tcp_rotation()`` converts with scipy.

Safety (docs/ur5.md):

- **Watchdog.** ur_rtde's control script re-issues the last ``speedL`` target until another command
  replaces it. At start the arm sets the script's watchdog (``setWatchdog``) to
  ``command_rate_hz / watchdog_periods``; every ``speed_l`` is followed by ``kickWatchdog``, and
  while no velocity is commanded (at rest, or during a ``move_l``) the owner thread kicks it. A
  control loop that stops calling ``speed_l`` for more than ``watchdog_periods`` ticks (or a stalled
  or crashed process) makes the controller stop the script and the arm.
- **One owner.** One thread (``ur5-control <ip>``) makes every call on the control interface;
  other threads hand it their commands and wait, so commands never interleave. Blocking motions run
  as asynchronous ones the owner watches, so the watchdog is fed throughout.
- **Faults.** Every motion command first asks ``fault()`` (e-stop, protective stop, safety mode,
  robot mode, connection, control script); on a fault it stops and raises ``ArmFaultError``. After a
  protective stop the operator has cleared on the teach pendant, ``fault()`` re-uploads the script.
- **Limits.** Speeds and accelerations above the configured limits are clamped (direction kept).
  With a workspace box, ``move_l`` refuses targets outside it and ``speed_l`` refuses a velocity
  that would leave it within one command period (``WorkspaceError``; the arm is stopped).

Example (real arm; an e-Series must be in Remote Control mode)::

    from control_pc.hardware.ur5 import UR5Arm, UR5Config
    cfg = UR5Config(ip="192.168.1.10", workspace_min_m=(-0.6, -0.6, 0.05), workspace_max_m=(0.6, 0.6, 0.8))
    with UR5Arm(cfg) as arm:
        arm.describe()                               # pose, safety and robot mode, script running
        arm.speed_l([0.02, 0, 0, 0, 0, 0])           # re-send every control tick
        arm.stop()

Example (no robot: the fake controller from the tests, run from the repository root)::

    from tests.fake_rtde import FakeUR
    robot = FakeUR()
    arm = UR5Arm(UR5Config(ip="fake"), control=robot.control(), receive=robot.receive())
    arm.speed_l([2.0, 0, 0, 0, 0, 0])                # sent as [0.25, 0, 0, 0, 0, 0]
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np

from control_pc.hardware.base import Arm, ArmFaultError, HardwareError

log = logging.getLogger(__name__)

FREQUENCIES_HZ = (125.0, 500.0)  # CB-series, e-Series

# RTDEReceiveInterface.getSafetyMode() / getRobotMode() (ur_rtde's documented values)
SAFETY_MODES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
                6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT",
                10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE", 12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
                13: "SYSTEM_THREE_POSITION_ENABLING_STOP"}
ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING", 3: "POWER_OFF",
               4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING", 8: "UPDATING_FIRMWARE"}
SAFETY_MOTION_OK = (1, 2)  # NORMAL, REDUCED
ROBOT_MODE_RUNNING = 7
AT_REST_M_S, AT_REST_RAD_S = 1e-3, 5e-3
SCRIPT_START_TIMEOUT_S = 5.0  # what ur_rtde's own waitForProgramRunning allows


class WorkspaceError(HardwareError, ValueError):
    """A commanded pose, or where a commanded velocity leads within one period, lies outside the
    configured workspace box."""


@dataclass(frozen=True)
class UR5Config:
    """How to reach the arm, how fast it may go, and how soon it stops when commands stop coming.

    ``frequency_hz`` is the RTDE rate (125 CB-series, 500 e-Series); ``command_rate_hz`` is how often
    the control loop re-sends ``speed_l`` (the camera rate, 60 Hz). The watchdog stops the script
    when no command arrives for ``watchdog_periods`` command periods. Speeds above
    ``max_speed_m_s`` (norm of the linear part) or ``max_angular_rad_s`` and accelerations above
    ``max_acceleration_m_s2`` are clamped. The workspace box (``workspace_min_m``/``workspace_max_m``,
    the TCP position in the base frame) is optional; give both corners or neither.
    """

    ip: str
    frequency_hz: float = 125.0
    command_rate_hz: float = 60.0
    watchdog_periods: float = 5.0
    max_speed_m_s: float = 0.25
    max_angular_rad_s: float = 0.5
    max_acceleration_m_s2: float = 1.0
    stop_acceleration_m_s2: float = 1.0  # deceleration used by stop() and on a fault
    workspace_min_m: Optional[tuple[float, float, float]] = None
    workspace_max_m: Optional[tuple[float, float, float]] = None
    command_timeout_s: float = 2.0  # the longest a caller waits for the owner thread to take a command
    move_timeout_s: float = 120.0  # the longest a blocking move_l may take

    def __post_init__(self) -> None:
        if not self.ip:
            raise ValueError("ip is empty; give the robot's address, e.g. 192.168.1.10")
        if float(self.frequency_hz) not in FREQUENCIES_HZ:
            raise ValueError(f"frequency_hz {self.frequency_hz} must be 125 (CB-series) or 500 (e-Series)")
        for key in ("command_rate_hz", "max_speed_m_s", "max_angular_rad_s", "max_acceleration_m_s2",
                    "stop_acceleration_m_s2", "command_timeout_s", "move_timeout_s"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{key} {value} must be a positive number")
        if self.command_rate_hz > self.frequency_hz:
            raise ValueError(f"command_rate_hz {self.command_rate_hz} exceeds the RTDE rate frequency_hz "
                             f"{self.frequency_hz}")
        if not (isinstance(self.watchdog_periods, (int, float)) and 2 <= self.watchdog_periods <= 30):
            raise ValueError(f"watchdog_periods {self.watchdog_periods} must be 2..30 command periods")
        if (self.workspace_min_m is None) != (self.workspace_max_m is None):
            raise ValueError("give both workspace_min_m and workspace_max_m, or neither")
        if self.workspace_min_m is not None:
            lo, hi = np.asarray(self.workspace_min_m, float), np.asarray(self.workspace_max_m, float)
            if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
                raise ValueError(f"workspace box {list(self.workspace_min_m)}..{list(self.workspace_max_m)} "
                                 f"must be two [x, y, z] corners with min < max on every axis")

    @property
    def period_s(self) -> float:
        """The RTDE period."""
        return 1.0 / float(self.frequency_hz)

    @property
    def command_period_s(self) -> float:
        return 1.0 / float(self.command_rate_hz)

    @property
    def watchdog_min_frequency_hz(self) -> float:
        return float(self.command_rate_hz) / float(self.watchdog_periods)


class _Job:
    __slots__ = ("fn", "done", "result", "error", "state", "lock")

    def __init__(self, fn: Callable[[], Any]) -> None:
        self.fn, self.done, self.lock = fn, threading.Event(), threading.Lock()
        self.result: Any = None
        self.error: Optional[BaseException] = None
        self.state = "queued"  # queued | running | abandoned


class _Owner:
    """The one thread that calls the control interface. ``call`` runs a function on it and waits;
    between jobs it runs ``idle`` at least once a period."""

    def __init__(self, name: str, period_s: float, idle: Callable[[], None]) -> None:
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._period_s, self._idle = period_s, idle
        self._stopping = threading.Event()
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.thread.start()

    def call(self, fn: Callable[[], Any], timeout_s: float, what: str) -> Any:
        if threading.current_thread() is self.thread:
            return fn()
        if self._stopping.is_set() or not self.thread.is_alive():
            raise HardwareError(f"{what}: the arm's control thread has ended (the arm is closed)")
        job = _Job(fn)
        self._jobs.put(job)
        if not job.done.wait(timeout_s):
            with job.lock:
                if job.state == "queued":
                    job.state = "abandoned"  # never runs: no stale command reaches the arm later
                    raise HardwareError(f"{what}: the arm's control thread did not take it within "
                                        f"{timeout_s:g} s (busy with another command)")
            job.done.wait()  # it is under way on the arm: wait for what it says
        if job.error is not None:
            raise job.error
        return job.result

    def close(self) -> None:
        self._stopping.set()
        self._jobs.put(None)
        if threading.current_thread() is not self.thread:
            self.thread.join(5.0)

    def _run(self) -> None:
        next_idle = time.monotonic()
        while True:
            try:
                job = self._jobs.get(timeout=max(0.0, next_idle - time.monotonic()))
            except queue.Empty:
                job = False
            if job is None:
                return
            if job:
                with job.lock:
                    if job.state == "abandoned":
                        continue
                    job.state = "running"
                try:
                    job.result = job.fn()
                except Exception as exc:  # noqa: BLE001 - handed to the waiting caller, who raises it
                    job.error = exc
                finally:
                    job.done.set()
            if time.monotonic() >= next_idle:
                try:
                    self._idle()
                except Exception as exc:  # noqa: BLE001 - the owner must outlive a failed kick
                    log.warning("arm control thread: %s: %s", type(exc).__name__, exc)
                next_idle = time.monotonic() + self._period_s


class UR5Arm(Arm):
    """The UR5 over RTDE. ``control``/``receive`` may be injected (already-built interface objects,
    e.g. fakes); otherwise both are built from ``config.ip`` with ur_rtde.

    Any thread may call any method; the control interface is used by the owner thread only.
    """

    name = "ur5"

    def __init__(self, config: UR5Config, control: Any = None, receive: Any = None) -> None:
        self.config = config
        self.ip = config.ip
        if control is None or receive is None:
            control, receive = _connect(config, control, receive)
        self._control = control
        self._receive = receive
        self._speed_active = False  # a speedL target other than rest may be running on the robot
        self._async_move = False  # an asynchronous moveL of ours may be under way
        self._async_progress_before = -1
        self._saw_protective_stop = False
        self._last_send_s = time.monotonic()
        self._closed = False
        self._owner = _Owner(f"ur5-control {config.ip}", config.command_period_s, self._idle)
        try:
            self._owner.call(self._arm_watchdog, config.command_timeout_s, f"arm at {self.ip}: setWatchdog")
        except HardwareError:
            self._closed = True
            self._owner.close()
            for interface in (control, receive):
                try:
                    interface.disconnect()
                except RuntimeError as exc:
                    log.warning("arm at %s: disconnect failed: %s", self.ip, exc)
            raise

    def __repr__(self) -> str:
        return f"UR5Arm(ip={self.ip!r}, frequency_hz={self.config.frequency_hz})"

    # -- state --

    def tcp_pose(self) -> np.ndarray:
        return self._vector6("getActualTCPPose")

    def tcp_speed(self) -> np.ndarray:
        """``[vx, vy, vz, wx, wy, wz]`` of the TCP as the controller measures it (m/s, rad/s)."""
        return self._vector6("getActualTCPSpeed")

    def tcp_wrench(self) -> np.ndarray:
        """``[fx, fy, fz, tx, ty, tz]`` at the TCP from the arm's own force estimate (N, N m)."""
        return self._vector6("getActualTCPForce")

    def fault(self) -> str:
        """'' when the arm accepts motion, else what is wrong and what to do. A control script that
        stopped for a protective stop which the operator has since cleared is re-uploaded here."""
        reason = self._safety_fault()
        if reason:
            return reason
        return self._owner.call(self._script_fault, self.config.command_timeout_s,
                                f"arm at {self.ip}: fault()")

    def moving(self) -> bool:
        """Whether the arm moves: an asynchronous ``move_l`` still under way
        (``getAsyncOperationProgress``), or the controller not reporting it steady (``isSteady``)."""
        return bool(self._owner.call(self._moving, self.config.command_timeout_s,
                                     f"arm at {self.ip}: moving()"))

    def describe(self) -> dict:
        """What a bring-up prints: pose, safety and robot mode by name, control script, stops, fault."""
        r = self._receive
        try:
            safety, mode = int(r.getSafetyMode()), int(r.getRobotMode())
            out = {"name": self.name, "ip": self.ip,
                   "tcp_pose": [round(float(v), 5) for v in r.getActualTCPPose()],
                   "safety_mode": SAFETY_MODES.get(safety, f"unknown ({safety})"),
                   "robot_mode": ROBOT_MODES.get(mode, f"unknown ({mode})"),
                   "protective_stopped": bool(r.isProtectiveStopped()),
                   "emergency_stopped": bool(r.isEmergencyStopped())}
        except RuntimeError as exc:
            raise HardwareError(f"arm at {self.ip}: cannot read its state ({exc}); "
                                f"is the robot still reachable?") from exc
        out["script_running"] = bool(self._owner.call(lambda: self._control.isProgramRunning(),
                                                      self.config.command_timeout_s,
                                                      f"arm at {self.ip}: describe()"))
        out["watchdog_min_frequency_hz"] = round(self.config.watchdog_min_frequency_hz, 3)
        out["fault"] = self.fault()
        return out

    def in_workspace(self, position_m: Sequence[float]) -> bool:
        """Whether an ``[x, y, z]`` TCP position lies inside the workspace box (always, with none)."""
        if self.config.workspace_min_m is None:
            return True
        xyz = np.asarray(position_m, float)[:3]
        return bool(np.all(xyz >= self.config.workspace_min_m) and np.all(xyz <= self.config.workspace_max_m))

    # -- motion --

    def clamp_velocity(self, velocity: Sequence[float]) -> np.ndarray:
        """The velocity with its linear and angular norms scaled down to the limits (directions kept)."""
        xd = np.asarray(velocity, float)
        if xd.shape != (6,) or not np.all(np.isfinite(xd)):
            raise ValueError(f"arm at {self.ip}: velocity {list(np.ravel(xd))} must be 6 finite numbers "
                             f"[vx, vy, vz, wx, wy, wz] (m/s, rad/s)")
        out = xd.copy()
        limits = ((slice(0, 3), self.config.max_speed_m_s), (slice(3, 6), self.config.max_angular_rad_s))
        for part, limit in limits:
            norm = float(np.linalg.norm(out[part]))
            if norm > limit:
                out[part] *= limit / norm
        return out

    def speed_l(self, velocity: Sequence[float], acceleration: float = 0.5, time_s: float = 0.0) -> None:
        """One control tick's velocity: clamped, checked against faults and the workspace box, sent
        with ``speedL`` and followed by ``kickWatchdog``. Re-send it every tick."""
        self._refuse_when_closed("speed_l")
        xd = self.clamp_velocity(velocity)
        acceleration = self._clamp_acceleration(acceleration)
        if not (math.isfinite(time_s) and time_s >= 0):
            raise ValueError(f"arm at {self.ip}: speed_l time_s {time_s} must be a number >= 0 (s)")
        self._refuse_on_fault("speed_l")
        self._check_velocity_workspace(xd)
        command = [float(v) for v in xd]
        self._owner.call(lambda: self._speed_job(command, acceleration, float(time_s)),
                         self.config.command_timeout_s, f"arm at {self.ip}: speed_l")

    def move_l(self, pose: Sequence[float], speed: float = 0.1, acceleration: float = 0.5,
               asynchronous: bool = False) -> None:
        """Linear move to a pose. It runs on the robot as an asynchronous ``moveL``; unless
        ``asynchronous``, this waits until ``moving()`` says it is over (the watchdog fed meanwhile)."""
        self._refuse_when_closed("move_l")
        target = np.asarray(pose, float)
        if target.shape != (6,) or not np.all(np.isfinite(target)):
            raise ValueError(f"arm at {self.ip}: pose {list(np.ravel(target))} must be 6 finite numbers "
                             f"[x, y, z, rx, ry, rz] (m, rotation vector rad)")
        if not self.in_workspace(target):
            raise WorkspaceError(f"arm at {self.ip}: move_l target {np.round(target, 4).tolist()} is outside "
                                 f"the workspace box {self._box()} m; fix the target, or workspace_min_m and "
                                 f"workspace_max_m in the arm's config")
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"arm at {self.ip}: move_l speed {speed} must be a positive number (m/s)")
        speed = min(float(speed), self.config.max_speed_m_s)
        acceleration = self._clamp_acceleration(acceleration)
        self._refuse_on_fault("move_l")
        command = [float(v) for v in target]
        self._owner.call(lambda: self._move_job(command, speed, acceleration), self._stop_timeout_s(),
                         f"arm at {self.ip}: move_l")
        if asynchronous:
            return
        deadline = time.monotonic() + self.config.move_timeout_s
        while self.moving():
            if time.monotonic() > deadline:
                self.stop()
                raise HardwareError(f"arm at {self.ip}: move_l to {np.round(target, 4).tolist()} took longer "
                                    f"than move_timeout_s {self.config.move_timeout_s:g} s; stopped it")
            time.sleep(self.config.command_period_s)
        reason = self.fault()
        if reason:
            raise ArmFaultError(f"arm at {self.ip}: move_l ended by a fault: {reason}")

    def stop(self) -> None:
        """Decelerate to rest at ``stop_acceleration_m_s2`` and check that the arm says it is at rest.

        Raises ``HardwareError`` when the controller did not take the stop and the arm still moves."""
        self._owner.call(self._stop_job, self._stop_timeout_s(), f"arm at {self.ip}: stop")

    def reupload_script(self) -> None:
        """Re-upload ur_rtde's control script and set the watchdog again (after the watchdog or
        another program stopped it). Refused while the robot is stopped by safety or not running."""
        reason = self._safety_fault()
        if reason:
            raise ArmFaultError(f"arm at {self.ip}: cannot re-upload the control script: {reason}")
        self._owner.call(self._reupload, SCRIPT_START_TIMEOUT_S + self.config.command_timeout_s,
                         f"arm at {self.ip}: reupload_script")

    def close(self) -> None:
        """Stop, then stop the control script and disconnect both interfaces; safe to call twice."""
        if self._closed:
            return
        try:
            self.stop()
        except HardwareError as exc:
            log.warning("%s", exc)
        self._closed = True

        def release() -> None:
            for method in ("stopScript", "disconnect"):
                call = getattr(self._control, method, None)
                if call is None:
                    continue
                try:
                    call()
                except RuntimeError as exc:
                    log.warning("arm at %s: %s failed while closing: %s", self.ip, method, exc)

        try:
            self._owner.call(release, self.config.command_timeout_s, f"arm at {self.ip}: close")
        except HardwareError as exc:
            log.warning("%s", exc)
        self._owner.close()
        try:
            self._receive.disconnect()
        except RuntimeError as exc:
            log.warning("arm at %s: receive disconnect failed while closing: %s", self.ip, exc)

    # -- on the owner thread --

    def _idle(self) -> None:
        """Once a command period: note a protective stop; while no velocity is commanded, feed the
        watchdog (a running speedL target is fed only by the control loop's own speed_l)."""
        if self._closed:
            return
        try:
            if self._receive.isProtectiveStopped():
                self._saw_protective_stop = True
        except RuntimeError:
            pass
        quiet_s = time.monotonic() - self._last_send_s
        if not self._speed_active and quiet_s >= self.config.command_period_s / 2:
            self._kick()

    def _kick(self) -> bool:
        ok = bool(self._control.kickWatchdog())
        self._last_send_s = time.monotonic()
        return ok

    def _arm_watchdog(self) -> None:
        hz = self.config.watchdog_min_frequency_hz
        if not self._call("setWatchdog", hz):
            reason = self._script_fault(recover=False) or self._safety_fault() or "no reason given"
            raise ArmFaultError(f"arm at {self.ip}: setWatchdog({hz:g} Hz) refused: {reason}")

    def _speed_job(self, xd: list[float], acceleration: float, time_s: float) -> None:
        if self._closed:
            raise HardwareError(f"arm at {self.ip}: speed_l after close(); build a new UR5Arm")
        if self._async_move and self._moving():
            raise HardwareError(f"arm at {self.ip}: speed_l refused: a move_l is under way; "
                                f"stop() it or wait until moving() is False")
        reason = self._script_fault()
        if reason:
            self._stop_quietly()
            raise ArmFaultError(f"arm at {self.ip}: speed_l refused: {reason}")
        if not self._call("speedL", xd, acceleration, time_s):
            self._refused("speedL")
        self._speed_active = True
        if not self._kick():
            self._refused("kickWatchdog")

    def _move_job(self, pose: list[float], speed: float, acceleration: float) -> None:
        if self._closed:
            raise HardwareError(f"arm at {self.ip}: move_l after close(); build a new UR5Arm")
        reason = self._script_fault()
        if reason:
            raise ArmFaultError(f"arm at {self.ip}: move_l refused: {reason}")
        if self._speed_active:
            self._stop_job()  # the script's speed thread and a move thread must not both drive the arm
        self._async_progress_before = int(self._control.getAsyncOperationProgress())
        if not self._call("moveL", pose, speed, acceleration, True):
            self._refused("moveL")
        self._async_move = True

    def _moving(self) -> bool:
        if self._async_move:
            progress = int(self._control.getAsyncOperationProgress())
            # >= 0: under way; the value from before the move: not started yet; any other negative: done
            not_started = progress == self._async_progress_before and self._control.isProgramRunning()
            if progress >= 0 or not_started:
                return True
            self._async_move = False
        if self._control.isProgramRunning():
            steady = bool(self._control.isSteady())
            self._last_send_s = time.monotonic()
            return not steady
        return not self._at_rest()

    def _stop_job(self) -> None:
        running = bool(self._control.isProgramRunning())
        if not self._speed_active and not self._async_move and self._at_rest():
            if running:
                self._kick()
            return
        decel = self.config.stop_acceleration_m_s2
        safety = self._safety_fault()
        told = []
        if running and not safety:
            if self._async_move:
                self._call("stopL", decel, True)  # ur_rtde's stopL answers nothing: the rest check judges
                told.append("stopL sent")
                self._async_move = False
            if self._speed_active or not told:
                ok = self._call("speedL", [0.0] * 6, decel, 0.0)  # returns at once; the owner keeps kicking
                told.append(f"speedL(0) {'taken' if ok else 'refused'}")
                self._speed_active = self._speed_active or ok
        else:
            told.append(f"nothing sent ({safety or 'the control script is not running'}: the controller "
                        f"stops the arm itself)")
            self._async_move = False
        deadline = time.monotonic() + self._stop_time_s() + 1.0
        while not self._at_rest():
            if time.monotonic() > deadline:
                raise HardwareError(f"arm at {self.ip}: stop failed, the arm still moves at "
                                    f"{np.round(self.tcp_speed(), 3).tolist()} ({'; '.join(told)}); "
                                    f"use the teach pendant's stop")
            if running:
                self._kick()
            time.sleep(self.config.period_s)
        if self._speed_active and self._control.isProgramRunning():
            if not self._call("speedStop", decel):  # at rest now: ends the script's speed thread at once
                if not self._safety_fault():  # a safety stop would explain it, and holds the arm itself
                    raise HardwareError(f"arm at {self.ip}: stop: speedStop refused with no fault reported "
                                        f"({'; '.join(told)}); the script may still hold a speed target: "
                                        f"use the teach pendant's stop")
        self._speed_active = False

    def _stop_quietly(self) -> None:
        try:
            self._stop_job()
        except (HardwareError, RuntimeError) as exc:
            log.warning("arm at %s: stopping failed: %s", self.ip, exc)

    def _script_fault(self, recover: bool = True) -> str:
        try:
            if not self._control.isConnected():
                return "the RTDE control connection is lost (reconnect the arm)"
            if self._control.isProgramRunning():
                if self._saw_protective_stop and not self._safety_fault():
                    self._saw_protective_stop = False  # the script outlived the stop: nothing to re-upload
                return ""
        except RuntimeError as exc:
            return f"cannot read the control script's state ({exc})"
        if recover and self._saw_protective_stop and not self._safety_fault():
            log.info("arm at %s: the protective stop was cleared; re-uploading the control script", self.ip)
            try:
                self._reupload()
                return ""
            except HardwareError as exc:
                return f"the protective stop was cleared but re-uploading the control script failed ({exc})"
        return ("the ur_rtde control script is not running (the watchdog stops it when commands stop "
                "arriving, and so does another program or the pendant's stop); call reupload_script() "
                "once the cause is understood")

    def _reupload(self) -> None:
        self._speed_active = self._async_move = False
        if not self._control.reuploadScript():
            raise HardwareError(f"arm at {self.ip}: reuploadScript failed (is the robot in Remote Control?)")
        deadline = time.monotonic() + SCRIPT_START_TIMEOUT_S
        while not self._control.isProgramRunning():
            if time.monotonic() > deadline:
                reason = self._safety_fault() or "no fault reported"
                raise HardwareError(f"arm at {self.ip}: the re-uploaded control script did not start within "
                                    f"{SCRIPT_START_TIMEOUT_S:g} s ({reason})")
            time.sleep(self.config.period_s)
        self._saw_protective_stop = False
        self._arm_watchdog()
        self._kick()
        log.info("arm at %s: control script re-uploaded, watchdog %.3g Hz", self.ip,
                 self.config.watchdog_min_frequency_hz)

    def _call(self, method: str, *args: Any) -> bool:
        try:
            ok = getattr(self._control, method)(*args)
        except RuntimeError as exc:
            raise HardwareError(f"arm at {self.ip}: {method} failed ({exc}); "
                                f"is the robot still reachable?") from exc
        finally:
            self._last_send_s = time.monotonic()
        return ok is not False

    def _refused(self, method: str) -> None:
        reason = self._safety_fault() or self._script_fault(recover=False) or \
            "the controller did not take it (is the ur_rtde control script running?)"
        self._stop_quietly()
        raise ArmFaultError(f"arm at {self.ip}: {method} refused: {reason}")

    # -- anywhere --

    def _safety_fault(self) -> str:
        """The receive interface's view (safe from any thread): connection, stops, modes."""
        r = self._receive
        try:
            if not r.isConnected():
                return "the RTDE receive connection is lost (reconnect the arm)"
            if r.isEmergencyStopped():
                return "emergency stop (release the e-stop and re-enable the arm on the teach pendant)"
            if r.isProtectiveStopped():
                self._saw_protective_stop = True
                return "protective stop (remove the cause, then unlock it on the teach pendant)"
            safety = int(r.getSafetyMode())
            if safety not in SAFETY_MOTION_OK:
                return (f"safety mode {SAFETY_MODES.get(safety, safety)} (clear it on the teach pendant)")
            mode = int(r.getRobotMode())
            if mode != ROBOT_MODE_RUNNING:
                return (f"robot mode {ROBOT_MODES.get(mode, mode)}, not RUNNING (power on and release the "
                        f"brakes on the teach pendant)")
        except RuntimeError as exc:
            return f"cannot read the arm's state ({exc})"
        return ""

    def _refuse_when_closed(self, action: str) -> None:
        if self._closed:
            raise HardwareError(f"arm at {self.ip}: {action} after close(); build a new UR5Arm")

    def _refuse_on_fault(self, action: str) -> None:
        reason = self._safety_fault()
        if reason:
            self._stop_from_caller()
            raise ArmFaultError(f"arm at {self.ip}: {action} refused: {reason}")

    def _stop_from_caller(self) -> None:
        try:
            self.stop()
        except HardwareError as exc:
            log.warning("%s", exc)

    def _check_velocity_workspace(self, xd: np.ndarray) -> None:
        if self.config.workspace_min_m is None:
            return
        here = self.tcp_pose()[:3]
        ahead = here + xd[:3] * self.config.command_period_s
        lo, hi = np.asarray(self.config.workspace_min_m), np.asarray(self.config.workspace_max_m)
        leaving = ((ahead > hi) & (xd[:3] > 0)) | ((ahead < lo) & (xd[:3] < 0))
        if np.any(leaving):
            axes = ", ".join("xyz"[i] for i in np.flatnonzero(leaving))
            self._stop_from_caller()
            period_ms = self.config.command_period_s * 1e3
            raise WorkspaceError(f"arm at {self.ip}: speed_l {np.round(xd, 4).tolist()} from "
                                 f"{np.round(here, 4).tolist()} would leave the workspace box "
                                 f"{self._box()} m on {axes} within one period ({period_ms:.1f} ms); "
                                 f"the arm is stopped")

    def _box(self) -> str:
        lo, hi = self.config.workspace_min_m, self.config.workspace_max_m
        return ", ".join(f"{axis} [{a:g}, {b:g}]" for axis, a, b in zip("xyz", lo, hi))

    def _at_rest(self) -> bool:
        v = self.tcp_speed()
        return float(np.linalg.norm(v[:3])) < AT_REST_M_S and float(np.linalg.norm(v[3:])) < AT_REST_RAD_S

    def _stop_time_s(self) -> float:
        return self.config.max_speed_m_s / self.config.stop_acceleration_m_s2

    def _stop_timeout_s(self) -> float:
        return self.config.command_timeout_s + self._stop_time_s() + 1.0

    def _clamp_acceleration(self, acceleration: float) -> float:
        if not (math.isfinite(acceleration) and acceleration > 0):
            raise ValueError(f"arm at {self.ip}: acceleration {acceleration} must be a positive number "
                             f"(m/s^2)")
        return min(float(acceleration), self.config.max_acceleration_m_s2)

    def _vector6(self, method: str) -> np.ndarray:
        try:
            values = np.asarray(getattr(self._receive, method)(), dtype=float)
        except RuntimeError as exc:
            raise HardwareError(f"arm at {self.ip}: {method} failed ({exc}); "
                                f"is the robot still reachable?") from exc
        if values.shape != (6,):
            raise HardwareError(f"arm at {self.ip}: {method} returned {values.tolist()}, not 6 numbers")
        return values


def _connect(config: UR5Config, control: Any, receive: Any) -> tuple[Any, Any]:
    """Build the missing RTDE interfaces with ur_rtde (imported here, not at module import)."""
    try:
        import rtde_control
        import rtde_receive
    except ImportError as exc:
        raise HardwareError(f"arm at {config.ip}: ur_rtde is not installed; pip install ur-rtde "
                            f"(or pip install .[rig]), or inject control= and receive= interfaces") from exc
    built = []
    try:
        if control is None:
            control = rtde_control.RTDEControlInterface(config.ip, float(config.frequency_hz))
            built.append(control)
        if receive is None:
            receive = rtde_receive.RTDEReceiveInterface(config.ip, float(config.frequency_hz))
    except RuntimeError as exc:
        for interface in built:
            getattr(interface, "disconnect", lambda: None)()
        raise HardwareError(f"arm at {config.ip}: ur_rtde could not connect ({exc}); is the robot on and "
                            f"reachable at {config.ip}, no other RTDE client holding its inputs, and "
                            f"(e-Series) in Remote Control mode?") from exc
    return control, receive
