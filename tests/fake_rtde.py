"""A fake UR controller behind ur_rtde's two interfaces (a test helper), built from ur_rtde's own code.

What it follows (ur_rtde 1.4-1.6, ``src/rtde_control_interface.cpp`` and ``scripts/rtde_control.script``):

- The robot runs on its own clock in its own thread, one controller cycle every 1/125 s, and catches
  up cycle by cycle when the thread wakes late, so where the arm is depends on when commands arrived,
  not on how this process is scheduled.
- ``speedL`` starts the script's speed thread, which re-issues ``speedl(target, a)`` every cycle
  until another command replaces the target: the arm keeps moving at the last target for ever. The
  velocity ramps toward the target at ``acceleration``.
- ``setWatchdog(f)`` runs ``rtde_set_watchdog("input_int_register_0", f, "stop")``: when no input
  update arrives for 1/f s, the controller stops the program. Every command ur_rtde sends (including
  the clear command after each non-realtime one, and ``kickWatchdog``) writes that register. A stopped
  program drops its watchdog, its speed and move threads, and the arm decelerates to rest.
- ``sendCommand``: False when the program is not running or the robot is protective- or
  emergency-stopped; realtime commands (``speedL``, ``kickWatchdog``) return at once; the others wait
  for the script to finish them, sending nothing meanwhile (a blocking ``moveL``, or ``speedStop``'s
  ``stopl``, which blocks until the arm is at rest).
- ``moveL(..., asynchronous=True)`` runs a move thread: ``getAsyncOperationProgress()`` is 0 while it
  runs and toggles between -1 and -2 at each finish; a move killed by ``stopL`` or a new move signals
  no finish. ``stopL`` returns None (it reports nothing).
- ``reuploadScript()`` stops a running script and sends it again; it returns True once sent, and the
  program does not start while the robot is stopped by safety or not in RUNNING mode.
- The RTDE control interface is not safe for concurrent use: every method here notes an overlap of
  two threads in ``interleaved``.

Assumed where ur_rtde does not say: a protective stop decelerates at 10 m/s^2 and ends the program
(e-Series behaviour); a program stop decelerates at ``program_stop_deceleration_m_s2`` (4 m/s^2).

The fake lives in the client's process, so it cannot tell a stalled client thread from a process the
machine did not schedule: its clock follows the wall clock, but a gap of more than
``max_clock_gap_s`` (25 ms) between two of its own readings counts as 25 ms (the whole world paused).
Its own thread reads the clock every 2 ms, so a client thread that stops commanding (the stall the
watchdog exists for) runs on the wall clock.

Example::

    robot = FakeUR(pose=[0.4, 0.0, 0.3, 0.0, 3.14, 0.0])
    control, receive = robot.control(), robot.receive()
    control.speedL([0.1, 0, 0, 0, 0, 0], 0.5)   # True; the arm moves until told otherwise
    robot.close()
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator, Sequence
from typing import Callable, Optional

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP = 1, 3, 7
ROBOT_POWER_OFF, ROBOT_IDLE, ROBOT_RUNNING = 3, 5, 7
BIT_PROTECTIVE, BIT_EMERGENCY = 2, 7  # getSafetyStatusBits
AT_REST_M_S = 1e-6


def _towards(value: np.ndarray, target: np.ndarray, step: float) -> np.ndarray:
    delta = target - value
    norm = float(np.linalg.norm(delta))
    return target.copy() if norm <= step else value + delta * (step / norm)


class FakeUR:
    """The robot: controller state, the control script's threads, its clock."""

    def __init__(self, pose: Sequence[float] = (0.4, 0.0, 0.3, 0.0, 3.14, 0.0), frequency_hz: float = 125.0,
                 program_stop_deceleration_m_s2: float = 4.0, clock: Callable[[], float] = time.monotonic,
                 max_clock_gap_s: float = 0.025):
        self.cycle_s = 1.0 / frequency_hz
        self._wall, self._wall_last, self._now = clock, clock(), 0.0
        self.max_clock_gap_s = max_clock_gap_s
        self.clock_gaps_s: list[float] = []  # the gaps that were cut short
        self.lock = threading.RLock()
        self.pose = np.asarray(pose, float).copy()
        self.velocity = np.zeros(6)
        self.wrench = np.zeros(6)
        self.program_stop_deceleration = program_stop_deceleration_m_s2
        self.safety_mode, self.robot_mode = SAFETY_NORMAL, ROBOT_RUNNING
        self.protective_stopped = self.emergency_stopped = False
        self.program_running = True  # the constructor uploaded the script and waited for it
        self.watchdog_hz: Optional[float] = None
        self.watchdog_expiries = 0
        self.program_stops: list[str] = []
        self.uploads = 1
        self.t = self.clock()
        self.last_input_s = self.t
        self.inputs = 0
        self._mode = "idle"  # idle | speed | move | stopping
        self._speed_target, self._speed_acc = np.zeros(6), 0.25
        self._stop_decel = 10.0
        self._move: Optional[dict] = None
        self._async_finished = self._async_register = -1  # reset_async_progress() leaves -1
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fake-ur-controller", daemon=True)
        self._thread.start()

    def control(self) -> FakeRTDEControl:
        return FakeRTDEControl(self)

    def receive(self) -> FakeRTDEReceive:
        return FakeRTDEReceive(self)

    def close(self) -> None:
        self._closed.set()
        self._thread.join(2.0)

    # ---- the controller's clock ------------------------------------------------------------
    def clock(self) -> float:
        """The robot's time (s): the wall clock, with gaps in this process's scheduling cut short."""
        with self.lock:
            wall = self._wall()
            gap = wall - self._wall_last
            if gap > self.max_clock_gap_s:
                self.clock_gaps_s.append(gap)
            self._now += min(gap, self.max_clock_gap_s)
            self._wall_last = wall
            return self._now

    def _run(self) -> None:
        while not self._closed.wait(0.002):
            self.advance()

    def advance(self) -> None:
        """Run every controller cycle up to now."""
        with self.lock:
            now = self.clock()
            while self.t + self.cycle_s <= now:
                self.t += self.cycle_s
                self._cycle(self.cycle_s)

    def _cycle(self, dt: float) -> None:
        if (self.program_running and self.watchdog_hz is not None
                and self.t - self.last_input_s > 1.0 / self.watchdog_hz):
            self.watchdog_expiries += 1
            self._program_stop("watchdog")
        if self._mode == "speed":
            lin = _towards(self.velocity[:3], self._speed_target[:3], self._speed_acc * dt)
            ang = _towards(self.velocity[3:], self._speed_target[3:], self._speed_acc * dt)
            self.velocity = np.concatenate([lin, ang])
        elif self._mode == "stopping":
            self.velocity = _towards(self.velocity, np.zeros(6), self._stop_decel * dt)
            if not np.any(self.velocity):
                self._mode = "idle"
        elif self._mode == "move":
            self._move_cycle(dt)
            return
        self._integrate(self.velocity, dt)

    def _integrate(self, velocity: np.ndarray, dt: float) -> None:
        self.pose[:3] += velocity[:3] * dt
        rotation = Rotation.from_rotvec(velocity[3:] * dt) * Rotation.from_rotvec(self.pose[3:])
        self.pose[3:] = rotation.as_rotvec()

    def _move_cycle(self, dt: float) -> None:
        m = self._move
        m["s"] = min(1.0, m["s"] + m["rate"] * dt)
        position = m["p0"] + (m["p1"] - m["p0"]) * m["s"]
        rotation = m["slerp"](m["s"])
        previous = self.pose.copy()
        self.pose = np.concatenate([position, rotation.as_rotvec()])
        turned = rotation * Rotation.from_rotvec(previous[3:]).inv()
        self.velocity = np.concatenate([(position - previous[:3]) / dt, turned.as_rotvec() / dt])
        if m["s"] >= 1.0:
            self.velocity = np.zeros(6)
            self._mode, self._move = "idle", None
            self._signal_async_finished()

    def _signal_async_finished(self) -> None:
        """signal_async_operation_finished(): toggles the script's async_finished, writes register 2."""
        self._async_finished = -2 if self._async_finished == -1 else -1
        self._async_register = self._async_finished

    def _stop_motion(self, decel: float) -> None:
        self._move = None
        self._stop_decel = decel
        self._mode = "stopping" if np.any(self.velocity) else "idle"

    def _program_stop(self, why: str) -> None:
        self.program_stops.append(why)
        self.program_running = False
        self.watchdog_hz = None  # "All watchdogs are removed on program stop"
        self._stop_motion(self.program_stop_deceleration)

    # ---- what the operator or the world does ----------------------------------------------
    def protective_stop(self, ends_program: bool = True) -> None:
        """A protective stop; ``ends_program=False`` for a controller whose program outlives it."""
        with self.lock:
            self.advance()
            self.protective_stopped, self.safety_mode = True, SAFETY_PROTECTIVE_STOP
            if ends_program:
                self._program_stop("protective stop")
            else:
                self._mode = "idle" if self._mode == "speed" else self._mode
                self._stop_motion(10.0)
            self._stop_decel = 10.0

    def unlock_protective_stop(self) -> None:
        """The operator clears it on the teach pendant; the program stays stopped."""
        with self.lock:
            self.protective_stopped, self.safety_mode = False, SAFETY_NORMAL

    def emergency_stop(self) -> None:
        with self.lock:
            self.advance()
            self.emergency_stopped, self.safety_mode = True, SAFETY_ROBOT_EMERGENCY_STOP
            self._program_stop("emergency stop")
            self.velocity = np.zeros(6)
            self.robot_mode = ROBOT_POWER_OFF

    def release_emergency_stop(self) -> None:
        with self.lock:
            self.emergency_stopped, self.safety_mode = False, SAFETY_NORMAL

    def power_on(self) -> None:
        with self.lock:
            self.robot_mode = ROBOT_RUNNING

    def at_rest(self) -> bool:
        with self.lock:
            self.advance()
            return bool(np.all(np.abs(self.velocity) < AT_REST_M_S)) and self._mode in ("idle", "speed")

    # ---- what the control script does ------------------------------------------------------
    def input_update(self) -> None:
        """An RTDE packet that writes input_int_register_0."""
        with self.lock:
            self.advance()
            self.last_input_s = self.clock()
            self.inputs += 1

    def accepts(self) -> bool:
        return self.program_running and not (self.protective_stopped or self.emergency_stopped)

    def start_move(self, pose: Sequence[float], speed: float) -> None:
        with self.lock:
            if self._move is not None or self._mode == "speed":  # stop_async_move(): killed, no signal
                self._move = None
            target = np.asarray(pose, float)
            r0, r1 = Rotation.from_rotvec(self.pose[3:]), Rotation.from_rotvec(target[3:])
            distance = float(np.linalg.norm(target[:3] - self.pose[:3]))
            angle = float((r1 * r0.inv()).magnitude())
            # moveL's speed is the tool speed; a move that is only a rotation goes at speed rad/s
            duration = max(distance / speed if distance > 1e-9 else angle / speed, self.cycle_s)
            slerp = Slerp([0.0, 1.0], Rotation.concatenate([r0, r1]))
            self._move = {"p0": self.pose[:3].copy(), "p1": target[:3].copy(), "s": 0.0,
                          "rate": 1.0 / duration, "slerp": lambda s: slerp([s])[0]}
            self._mode = "move"
            self._async_register = 0  # signal_async_operation_started()

    def start_speed(self, xd: Sequence[float], acceleration: float) -> None:
        with self.lock:
            self._speed_target, self._speed_acc = np.asarray(xd, float).copy(), float(acceleration)
            self._mode = "speed"

    def kill_move(self) -> None:
        with self.lock:
            self._move = None
            if self._mode == "move":
                self._mode = "stopping" if np.any(self.velocity) else "idle"

    def stopl(self, decel: float) -> None:
        with self.lock:
            self._stop_motion(decel)

    def upload(self) -> None:
        with self.lock:
            self.uploads += 1
            if self.program_running:
                self._program_stop("stopScript before re-upload")
            if self.protective_stopped or self.emergency_stopped or self.robot_mode != ROBOT_RUNNING:
                return  # the controller does not start a program now
            self.program_running = True
            self.watchdog_hz = None
            self._async_finished = self._async_register = -1
            self.last_input_s = self.clock()

    def move_under_way(self) -> bool:
        with self.lock:
            self.advance()
            return self._move is not None


class FakeRTDEControl:
    """``rtde_control.RTDEControlInterface`` over a ``FakeUR``; records (name, args, thread) per call."""

    def __init__(self, robot: FakeUR) -> None:
        self.robot = robot
        self.calls: list[tuple[str, tuple, str]] = []
        self.interleaved: list[tuple[str, str, str]] = []  # (method, thread, thread already inside)
        self.connected = True
        self._inside: Optional[str] = None
        self._guard_lock = threading.Lock()

    def names(self) -> list[str]:
        return [name for name, _, _ in self.calls]

    @contextlib.contextmanager
    def _call(self, name: str, *args) -> Iterator[None]:
        me = threading.current_thread().name
        with self._guard_lock:
            self.calls.append((name, args, me))
            other = self._inside
            if other is not None and other != me:
                self.interleaved.append((name, me, other))
            self._inside = me
        try:
            yield
        finally:
            with self._guard_lock:
                if self._inside == me:
                    self._inside = None

    def _send(self, realtime: bool, apply: Callable[[], None],
              done: Optional[Callable[[], bool]] = None) -> bool:
        """ur_rtde's sendCommand."""
        r = self.robot
        if not self.connected:
            raise RuntimeError("RTDEControlInterface: Lost connection to robot")
        r.advance()
        if not r.accepts():
            r.input_update()  # sendClearCommand()
            return False
        r.input_update()
        apply()
        if realtime:
            return True
        while done is not None:
            with r.lock:
                r.advance()
                if not r.accepts():
                    break
                if done():
                    break
            time.sleep(0.001)
        ok = r.accepts()
        r.input_update()  # sendClearCommand()
        return ok

    def speedL(self, xd: Sequence[float], acceleration: float = 0.25, time: float = 0.0) -> bool:  # noqa: A002
        with self._call("speedL", list(xd), acceleration, time):
            return self._send(True, lambda: self.robot.start_speed(xd, acceleration))

    def speedStop(self, a: float = 10.0) -> bool:
        with self._call("speedStop", a):
            return self._send(False, lambda: self.robot.stopl(a), done=self.robot.at_rest)

    def moveL(self, pose: Sequence[float], speed: float = 0.25, acceleration: float = 1.2,
              asynchronous: bool = False) -> bool:
        with self._call("moveL", list(pose), speed, acceleration, asynchronous):
            done = None if asynchronous else (lambda: not self.robot.move_under_way())
            return self._send(False, lambda: self.robot.start_move(pose, speed), done=done)

    def stopL(self, a: float = 10.0, asynchronous: bool = False) -> None:
        with self._call("stopL", a, asynchronous):
            def apply() -> None:
                self.robot.kill_move()
                self.robot.stopl(a)
            self._send(False, apply, done=None if asynchronous else self.robot.at_rest)

    def setWatchdog(self, min_frequency: float = 10.0) -> bool:
        with self._call("setWatchdog", min_frequency):
            def apply() -> None:
                self.robot.watchdog_hz = float(min_frequency)
            return self._send(False, apply, done=lambda: True)

    def kickWatchdog(self) -> bool:
        with self._call("kickWatchdog"):
            return self._send(True, lambda: None)

    def isSteady(self) -> bool:
        with self._call("isSteady"):
            return self._send(False, lambda: None, done=lambda: True) and self.robot.at_rest()

    def getAsyncOperationProgress(self) -> int:
        with self._call("getAsyncOperationProgress"):
            self.robot.advance()
            return self.robot._async_register

    def isProgramRunning(self) -> bool:
        with self._call("isProgramRunning"):
            self.robot.advance()
            return self.robot.program_running

    def reuploadScript(self) -> bool:
        with self._call("reuploadScript"):
            self.robot.upload()
            return True

    def stopScript(self) -> None:
        with self._call("stopScript"):
            with self.robot.lock:
                if self.robot.program_running:
                    self.robot._program_stop("stopScript")

    def isConnected(self) -> bool:
        return self.connected

    def disconnect(self) -> None:
        with self._call("disconnect"):
            self.connected = False


class FakeRTDEReceive:
    """``rtde_receive.RTDEReceiveInterface`` over a ``FakeUR`` (reads are safe from any thread)."""

    def __init__(self, robot: FakeUR) -> None:
        self.robot = robot
        self.connected = True

    def _state(self) -> FakeUR:
        if not self.connected:
            raise RuntimeError("RTDEReceiveInterface: not connected")
        self.robot.advance()
        return self.robot

    def getActualTCPPose(self) -> list[float]:
        return self._state().pose.tolist()

    def getActualTCPSpeed(self) -> list[float]:
        return self._state().velocity.tolist()

    def getActualTCPForce(self) -> list[float]:
        return self._state().wrench.tolist()

    def isProtectiveStopped(self) -> bool:
        return self._state().protective_stopped

    def isEmergencyStopped(self) -> bool:
        return self._state().emergency_stopped

    def getSafetyMode(self) -> int:
        return self._state().safety_mode

    def getRobotMode(self) -> int:
        return self._state().robot_mode

    def getSafetyStatusBits(self) -> int:
        r = self._state()
        return (1 << BIT_PROTECTIVE) * r.protective_stopped | (1 << BIT_EMERGENCY) * r.emergency_stopped \
            | (r.safety_mode == SAFETY_NORMAL)

    def getRobotStatus(self) -> int:
        r = self._state()
        return (r.robot_mode == ROBOT_RUNNING) | (2 * r.program_running)

    def isConnected(self) -> bool:
        return self.connected

    def disconnect(self) -> None:
        self.connected = False
