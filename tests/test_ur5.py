"""The UR5 backend against a fake RTDE pair; the lazy ur_rtde import."""

from __future__ import annotations

import importlib
import sys
import types

import numpy as np
import pytest
from fake_rtde import FakeRTDEControl, FakeRTDEReceive  # tests/ is on sys.path under pytest
from scipy.spatial.transform import Rotation

from control_pc.hardware.base import ArmFaultError, HardwareError
from control_pc.hardware.ur5 import UR5Arm, UR5Config, WorkspaceError

IP = "10.0.0.5"


@pytest.fixture
def rig():
    receive = FakeRTDEReceive(pose=[0.4, 0.0, 0.3, 0.0, 3.14, 0.0])
    control = FakeRTDEControl(receive)
    cfg = UR5Config(ip=IP, max_speed_m_s=0.25, max_angular_rad_s=0.5, max_acceleration_m_s2=1.0,
                    workspace_min_m=(-0.6, -0.6, 0.05), workspace_max_m=(0.6, 0.6, 0.8))
    arm = UR5Arm(cfg, control=control, receive=receive)
    yield arm, control, receive
    arm.close()


def last_speed_l(control: FakeRTDEControl) -> np.ndarray:
    name, (xd, _acc, _time) = [c for c in control.calls if c[0] == "speedL"][-1]
    return np.asarray(xd)


def test_speed_is_clamped_to_the_configured_max_with_direction_kept(rig):
    arm, control, _ = rig
    arm.speed_l([2.0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(last_speed_l(control), [0.25, 0, 0, 0, 0, 0])

    arm.speed_l([1.2, -1.6, 0, 0, 0, 3.0], acceleration=5.0)  # |v| = 2 m/s, |w| = 3 rad/s
    xd = last_speed_l(control)
    np.testing.assert_allclose(xd, [0.15, -0.2, 0, 0, 0, 0.5])
    assert control.calls[-1][1][1] == 1.0  # acceleration clamped too

    arm.speed_l([0.01, 0.02, 0, 0.1, 0, 0], acceleration=0.3, time_s=0.0)  # within limits: unchanged
    np.testing.assert_allclose(last_speed_l(control), [0.01, 0.02, 0, 0.1, 0, 0])
    assert control.calls[-1][1][1:] == (0.3, 0.0)


def test_speed_l_moves_the_fake_pose(rig):
    arm, _, _ = rig
    start = arm.tcp_pose()
    for _ in range(125):  # one second at 125 Hz
        arm.speed_l([0.1, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(arm.tcp_pose()[:3] - start[:3], [0.1, 0, 0], atol=1e-9)


def test_tcp_pose_and_rotation_from_a_rotation_vector(rig):
    arm, _, receive = rig
    rotvec = [0.3, -1.2, 2.0]
    receive.pose = np.array([0.1, -0.2, 0.5, *rotvec])
    pose = arm.tcp_pose()
    assert isinstance(pose, np.ndarray) and pose.shape == (6,)
    np.testing.assert_allclose(pose, [0.1, -0.2, 0.5, *rotvec])
    expected = Rotation.from_rotvec(rotvec).as_matrix()
    np.testing.assert_allclose(arm.tcp_rotation().as_matrix(), expected, atol=1e-12)
    assert not np.allclose(Rotation.from_euler("xyz", rotvec).as_matrix(), expected)  # not rpy


def test_protective_stop_makes_speed_l_stop_and_raise(rig):
    arm, control, receive = rig
    arm.speed_l([0.05, 0, 0, 0, 0, 0])
    receive.protective_stopped = True
    assert "protective stop" in arm.fault()
    n_speed_l = control.names().count("speedL")
    with pytest.raises(ArmFaultError, match="protective stop") as err:
        arm.speed_l([0.05, 0, 0, 0, 0, 0])
    assert IP in str(err.value)
    assert control.names()[-1] == "speedStop"
    assert control.names().count("speedL") == n_speed_l  # nothing was sent
    with pytest.raises(ArmFaultError):
        arm.move_l([0.3, 0, 0.3, 0, 3.14, 0])
    assert "moveL" not in control.names()


def test_emergency_stop_is_a_fault(rig):
    arm, _, receive = rig
    assert arm.fault() == ""
    receive.emergency_stopped = True
    assert "emergency stop" in arm.fault()


def test_refused_command_raises(rig):
    arm, control, _ = rig
    control.script_running = False  # speedL returns False, like ur_rtde when the script is not running
    with pytest.raises(ArmFaultError, match="speedL refused"):
        arm.speed_l([0.05, 0, 0, 0, 0, 0])
    assert control.names()[-1] == "speedStop"


def test_move_l_outside_the_workspace_raises_before_anything_is_sent(rig):
    arm, control, _ = rig
    with pytest.raises(WorkspaceError) as err:
        arm.move_l([0.9, 0.0, 0.3, 0, 3.14, 0])
    message = str(err.value)
    assert IP in message and "0.9" in message and "x [-0.6, 0.6]" in message
    assert control.calls == []


def test_move_l_clamps_its_speed(rig):
    arm, control, receive = rig
    target = [0.3, 0.1, 0.4, 0.0, 3.0, 0.1]
    arm.move_l(target, speed=3.0, acceleration=0.4, asynchronous=True)
    assert control.calls[-1] == ("moveL", (target, 0.25, 0.4, True))
    np.testing.assert_allclose(receive.pose, target)
    arm.stop()  # after an asynchronous move, stop() ends it with stopL too
    assert control.names()[-2:] == ["speedStop", "stopL"]


def test_close_stops_then_releases(rig):
    arm, control, receive = rig
    arm.close()
    assert control.names() == ["speedStop", "stopScript", "disconnect"]
    assert not receive.connected
    arm.close()
    assert control.names().count("disconnect") == 1


def test_config_is_validated():
    with pytest.raises(ValueError, match="125"):
        UR5Config(ip=IP, frequency_hz=200)
    with pytest.raises(ValueError, match="both"):
        UR5Config(ip=IP, workspace_min_m=(0, 0, 0))
    with pytest.raises(ValueError, match="min < max"):
        UR5Config(ip=IP, workspace_min_m=(0, 0, 0), workspace_max_m=(1, -1, 1))


def test_module_imports_without_ur_rtde_and_construction_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "rtde_control", None)  # None makes `import rtde_control` fail
    monkeypatch.setitem(sys.modules, "rtde_receive", None)
    monkeypatch.delitem(sys.modules, "control_pc.hardware.ur5", raising=False)
    ur5 = importlib.import_module("control_pc.hardware.ur5")
    with pytest.raises(HardwareError, match="pip install ur-rtde") as err:
        ur5.UR5Arm(ur5.UR5Config(ip=IP))
    assert IP in str(err.value)


def test_no_robot_at_the_ip_becomes_a_hardware_error(monkeypatch):
    disconnected = []

    class Control:
        def __init__(self, ip, frequency):
            self.ip = ip

        def disconnect(self):
            disconnected.append(self.ip)

    class Receive:
        def __init__(self, ip, frequency):
            raise RuntimeError("One of the RTDE input registers are already in use!")

    monkeypatch.setitem(sys.modules, "rtde_control", types.SimpleNamespace(RTDEControlInterface=Control))
    monkeypatch.setitem(sys.modules, "rtde_receive", types.SimpleNamespace(RTDEReceiveInterface=Receive))
    with pytest.raises(HardwareError, match="could not connect") as err:
        UR5Arm(UR5Config(ip=IP))
    assert IP in str(err.value) and "already in use" in str(err.value)
    assert disconnected == [IP]  # the half-built control interface was released
