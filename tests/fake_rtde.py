"""A fake ur_rtde control + receive pair (a test helper): records calls and integrates speedL into a pose.

Each ``speedL`` call holds its velocity for one control period (``period_s``, 1/125 s by default)
and moves the pose by it, as one streamed cycle would; ``step(dt_s)`` integrates further. The
angular velocity is in the base frame, so the rotation is ``R <- exp(w dt) R``. Set
``receive.protective_stopped`` / ``receive.emergency_stopped`` to inject a fault.

Example::

    receive = FakeRTDEReceive(pose=[0.4, 0.0, 0.3, 0.0, 3.14, 0.0])
    control = FakeRTDEControl(receive)
    control.speedL([0.125, 0, 0, 0, 0, 0], 0.5, 0.0)
    receive.getActualTCPPose()[0]        # 0.401
    control.calls[-1]                    # ('speedL', ([0.125, 0, 0, 0, 0, 0], 0.5, 0.0))
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation


class FakeRTDEReceive:
    def __init__(self, pose: Sequence[float] = (0.4, 0.0, 0.3, 0.0, 3.14, 0.0)) -> None:
        self.pose = np.asarray(pose, float).copy()
        self.wrench = np.zeros(6)
        self.protective_stopped = False
        self.emergency_stopped = False
        self.connected = True

    def getActualTCPPose(self) -> list[float]:
        return self.pose.tolist()

    def getActualTCPForce(self) -> list[float]:
        return self.wrench.tolist()

    def isProtectiveStopped(self) -> bool:
        return self.protective_stopped

    def isEmergencyStopped(self) -> bool:
        return self.emergency_stopped

    def isConnected(self) -> bool:
        return self.connected

    def disconnect(self) -> None:
        self.connected = False


class FakeRTDEControl:
    def __init__(self, receive: FakeRTDEReceive, period_s: float = 1 / 125) -> None:
        self.receive = receive
        self.period_s = period_s
        self.velocity = np.zeros(6)
        self.calls: list[tuple[str, tuple]] = []
        self.connected = True
        self.script_running = True

    def names(self) -> list[str]:
        return [name for name, _ in self.calls]

    def _accepts(self) -> bool:
        r = self.receive
        return self.connected and self.script_running and not (r.protective_stopped or r.emergency_stopped)

    def speedL(self, xd: Sequence[float], acceleration: float = 0.25, time: float = 0.0) -> bool:
        self.calls.append(("speedL", (list(xd), acceleration, time)))
        if not self._accepts():
            return False
        self.velocity = np.asarray(xd, float).copy()
        self.step(self.period_s)
        return True

    def speedStop(self, a: float = 10.0) -> None:
        self.calls.append(("speedStop", (a,)))
        self.velocity = np.zeros(6)

    def moveL(self, pose: Sequence[float], speed: float = 0.25, acceleration: float = 1.2,
              asynchronous: bool = False) -> bool:
        self.calls.append(("moveL", (list(pose), speed, acceleration, asynchronous)))
        if not self._accepts():
            return False
        self.receive.pose = np.asarray(pose, float).copy()
        return True

    def stopL(self, a: float = 10.0) -> None:
        self.calls.append(("stopL", (a,)))

    def step(self, dt_s: float) -> None:
        pose = self.receive.pose
        pose[:3] += self.velocity[:3] * dt_s
        rotation = Rotation.from_rotvec(self.velocity[3:] * dt_s) * Rotation.from_rotvec(pose[3:])
        pose[3:] = rotation.as_rotvec()

    def isConnected(self) -> bool:
        return self.connected

    def stopScript(self) -> None:
        self.calls.append(("stopScript", ()))
        self.script_running = False

    def disconnect(self) -> None:
        self.calls.append(("disconnect", ()))
        self.connected = False
