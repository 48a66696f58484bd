"""The UR5 arm through ur_rtde (PyPI ``ur-rtde``: modules ``rtde_control`` and ``rtde_receive``).

ur_rtde is imported only when an arm is constructed without injected interfaces, so the rest of
the project (and the mock rig) imports without it; install it with ``pip install ur-rtde`` or
``pip install .[rig]``. Poses are ``[x, y, z, rx, ry, rz]`` in the base frame, metres and an
axis-angle rotation vector (not roll-pitch-yaw); ``tcp_rotation()`` converts with scipy.

Every motion command first asks ``fault()``; on a protective or emergency stop (or a lost
connection) it sends ``speedStop`` and raises ``ArmFaultError`` naming the arm and the fault.
Speeds and accelerations above the configured limits are clamped (direction preserved), and with a
workspace box configured ``move_l`` refuses targets outside it before anything is sent.
``speed_l`` must be re-sent every cycle (125 Hz on a CB-series UR5, 500 Hz on an e-Series).

Example (real arm; an e-Series must be in Remote Control mode)::

    from control_pc.hardware.ur5 import UR5Arm, UR5Config
    cfg = UR5Config(ip="192.168.1.10", workspace_min_m=(-0.6, -0.6, 0.05), workspace_max_m=(0.6, 0.6, 0.8))
    with UR5Arm(cfg) as arm:
        arm.tcp_pose()                               # array([x, y, z, rx, ry, rz])
        arm.speed_l([0.02, 0, 0, 0, 0, 0])           # re-send every cycle
        arm.stop()

Example (no robot: the fake RTDE pair from the tests, run from the repository root)::

    from tests.fake_rtde import FakeRTDEControl, FakeRTDEReceive
    receive = FakeRTDEReceive()
    arm = UR5Arm(UR5Config(ip="fake"), control=FakeRTDEControl(receive), receive=receive)
    arm.speed_l([2.0, 0, 0, 0, 0, 0])                # sent as [0.25, 0, 0, 0, 0, 0]
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from control_pc.hardware.base import Arm, ArmFaultError, HardwareError

log = logging.getLogger(__name__)

FREQUENCIES_HZ = (125.0, 500.0)  # CB-series, e-Series


class WorkspaceError(HardwareError, ValueError):
    """A commanded pose lies outside the configured workspace box."""


@dataclass(frozen=True)
class UR5Config:
    """How to reach the arm and how fast it may go.

    Speeds above ``max_speed_m_s`` (norm of the linear part) or ``max_angular_rad_s`` (norm of the
    angular part) and accelerations above ``max_acceleration_m_s2`` are clamped. The workspace box
    (``workspace_min_m``/``workspace_max_m``, the TCP position in the base frame) is optional; give
    both corners or neither.
    """

    ip: str
    frequency_hz: float = 125.0
    max_speed_m_s: float = 0.25
    max_angular_rad_s: float = 0.5
    max_acceleration_m_s2: float = 1.0
    stop_acceleration_m_s2: float = 1.0  # deceleration used by stop() and on a fault
    workspace_min_m: Optional[tuple[float, float, float]] = None
    workspace_max_m: Optional[tuple[float, float, float]] = None

    def __post_init__(self) -> None:
        if not self.ip:
            raise ValueError("ip is empty; give the robot's address, e.g. 192.168.1.10")
        if float(self.frequency_hz) not in FREQUENCIES_HZ:
            raise ValueError(f"frequency_hz {self.frequency_hz} must be 125 (CB-series) or 500 (e-Series)")
        for key in ("max_speed_m_s", "max_angular_rad_s", "max_acceleration_m_s2", "stop_acceleration_m_s2"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{key} {value} must be a positive number")
        if (self.workspace_min_m is None) != (self.workspace_max_m is None):
            raise ValueError("give both workspace_min_m and workspace_max_m, or neither")
        if self.workspace_min_m is not None:
            lo, hi = np.asarray(self.workspace_min_m, float), np.asarray(self.workspace_max_m, float)
            if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
                raise ValueError(f"workspace box {list(self.workspace_min_m)}..{list(self.workspace_max_m)} "
                                 f"must be two [x, y, z] corners with min < max on every axis")

    @property
    def period_s(self) -> float:
        return 1.0 / float(self.frequency_hz)


class UR5Arm(Arm):
    """The UR5 over RTDE. ``control``/``receive`` may be injected (already-built interface objects,
    e.g. fakes); otherwise both are built from ``config.ip`` with ur_rtde.

    Drive it from one thread (the control loop); ``stop()`` may be called from another.
    """

    name = "ur5"

    def __init__(self, config: UR5Config, control: Any = None, receive: Any = None) -> None:
        self.config = config
        self.ip = config.ip
        if control is None or receive is None:
            control, receive = _connect(config, control, receive)
        self._control = control
        self._receive = receive
        self._async_move = False
        self._closed = False

    def __repr__(self) -> str:
        return f"UR5Arm(ip={self.ip!r}, frequency_hz={self.config.frequency_hz})"

    # -- state --

    def tcp_pose(self) -> np.ndarray:
        return self._vector6("getActualTCPPose")

    def tcp_wrench(self) -> np.ndarray:
        """``[fx, fy, fz, tx, ty, tz]`` at the TCP from the arm's own force estimate (N, N m)."""
        return self._vector6("getActualTCPForce")

    def fault(self) -> str:
        checks = (
            (self._receive, "isEmergencyStopped", True,
             "emergency stop (release the e-stop and re-enable the arm on the teach pendant)"),
            (self._receive, "isProtectiveStopped", True,
             "protective stop (remove the cause, then unlock it on the teach pendant)"),
            (self._control, "isConnected", False, "the RTDE control connection is lost (reconnect the arm)"),
            (self._receive, "isConnected", False, "the RTDE receive connection is lost (reconnect the arm)"),
        )
        for interface, method, bad, reason in checks:
            check = getattr(interface, method, None)
            if check is None:
                continue
            try:
                if bool(check()) == bad:
                    return reason
            except RuntimeError as exc:
                return f"cannot read the arm's state ({method}: {exc})"
        return ""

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
        xd = self.clamp_velocity(velocity)
        acceleration = self._clamp_acceleration(acceleration)
        self._check_fault("speed_l")
        self._async_move = False
        self._send("speedL", [float(v) for v in xd], acceleration, float(time_s))

    def move_l(self, pose: Sequence[float], speed: float = 0.1, acceleration: float = 0.5,
               asynchronous: bool = False) -> None:
        target = np.asarray(pose, float)
        if target.shape != (6,) or not np.all(np.isfinite(target)):
            raise ValueError(f"arm at {self.ip}: pose {list(np.ravel(target))} must be 6 finite numbers "
                             f"[x, y, z, rx, ry, rz] (m, rotation vector rad)")
        if not self.in_workspace(target):
            lo, hi = self.config.workspace_min_m, self.config.workspace_max_m
            box = ", ".join(f"{axis} [{a:g}, {b:g}]" for axis, a, b in zip("xyz", lo, hi))
            raise WorkspaceError(f"arm at {self.ip}: move_l target {np.round(target, 4).tolist()} is outside "
                                 f"the workspace box {box} m; fix the target, or workspace_min_m and "
                                 f"workspace_max_m in the arm's config")
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"arm at {self.ip}: move_l speed {speed} must be a positive number (m/s)")
        speed = min(float(speed), self.config.max_speed_m_s)
        acceleration = self._clamp_acceleration(acceleration)
        self._check_fault("move_l")
        self._async_move = bool(asynchronous)
        self._send("moveL", [float(v) for v in target], speed, acceleration, bool(asynchronous))

    def stop(self) -> None:
        """``speedStop`` (and ``stopL`` after an asynchronous ``move_l``) at ``stop_acceleration_m_s2``."""
        deceleration = self.config.stop_acceleration_m_s2
        try:
            self._control.speedStop(deceleration)
            if self._async_move and hasattr(self._control, "stopL"):
                self._control.stopL(deceleration)
                self._async_move = False
        except RuntimeError as exc:
            raise HardwareError(f"arm at {self.ip}: stopping failed ({exc}); "
                                f"use the teach pendant's stop") from exc

    def close(self) -> None:
        """Stop, then stop the control script and disconnect both interfaces; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self.stop()
        except HardwareError as exc:
            log.warning("%s", exc)
        for interface, method in ((self._control, "stopScript"), (self._control, "disconnect"),
                                  (self._receive, "disconnect")):
            call = getattr(interface, method, None)
            if call is None:
                continue
            try:
                call()
            except RuntimeError as exc:
                log.warning("arm at %s: %s failed while closing: %s", self.ip, method, exc)

    # -- internals --

    def _clamp_acceleration(self, acceleration: float) -> float:
        if not (math.isfinite(acceleration) and acceleration > 0):
            raise ValueError(f"arm at {self.ip}: acceleration {acceleration} must be a positive number "
                             f"(m/s^2)")
        return min(float(acceleration), self.config.max_acceleration_m_s2)

    def _check_fault(self, action: str) -> None:
        reason = self.fault()
        if reason:
            self._stop_quietly()
            raise ArmFaultError(f"arm at {self.ip}: {action} refused: {reason}")

    def _stop_quietly(self) -> None:
        try:
            self._control.speedStop(self.config.stop_acceleration_m_s2)
        except RuntimeError as exc:
            log.warning("arm at %s: speedStop failed: %s", self.ip, exc)

    def _send(self, method: str, *args: Any) -> None:
        if self._closed:
            raise HardwareError(f"arm at {self.ip}: {method} after close(); build a new UR5Arm")
        try:
            ok = getattr(self._control, method)(*args)
        except RuntimeError as exc:
            self._stop_quietly()
            raise HardwareError(f"arm at {self.ip}: {method} failed ({exc}); "
                                f"is the robot still reachable?") from exc
        if ok is False:  # ur_rtde returns False when the controller did not take the command
            reason = self.fault() or "the controller did not take it (is the ur_rtde control script running?)"
            self._stop_quietly()
            raise ArmFaultError(f"arm at {self.ip}: {method} refused: {reason}")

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
