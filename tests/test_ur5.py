"""The UR5 backend against a fake UR controller that behaves as ur_rtde's control script does
(tests/fake_rtde.py): the watchdog, one owning thread, faults and recovery, the workspace box."""

from __future__ import annotations

import importlib
import sys
import threading
import time
import types

import numpy as np
import pytest
from fake_rtde import ROBOT_POWER_OFF, FakeUR  # tests/ is on sys.path under pytest
from scipy.spatial.transform import Rotation

from control_pc.hardware.base import ArmFaultError, HardwareError
from control_pc.hardware.mock import MockArm
from control_pc.hardware.ur5 import UR5Arm, UR5Config, WorkspaceError
from microtac_farm.sim.world.api import WorldAPI

IP = "10.0.0.5"
START = [0.4, 0.0, 0.3, 0.0, 3.14, 0.0]
CONFIG = UR5Config(ip=IP, max_speed_m_s=0.25, max_angular_rad_s=0.5, max_acceleration_m_s2=1.0,
                   workspace_min_m=(-0.6, -0.6, 0.05), workspace_max_m=(0.6, 0.6, 0.8))


@pytest.fixture
def rig():
    robot = FakeUR(pose=START)
    control, receive = robot.control(), robot.receive()
    arm = UR5Arm(CONFIG, control=control, receive=receive)
    yield arm, control, robot
    arm.close()
    robot.close()


def speed_ls(control) -> list[np.ndarray]:
    return [np.asarray(args[0]) for name, args, _ in control.calls if name == "speedL"]


def position(robot: FakeUR) -> np.ndarray:
    with robot.lock:
        robot.advance()
        return robot.pose[:3].copy()


def wait_for(condition, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


# ---- the watchdog ------------------------------------------------------------------------------

def test_the_watchdog_is_set_at_start_and_kicked_after_every_speed_l(rig):
    arm, control, robot = rig
    assert ("setWatchdog", (CONFIG.watchdog_min_frequency_hz,)) in [c[:2] for c in control.calls]
    assert robot.watchdog_hz == pytest.approx(60.0 / 5.0)
    for _ in range(5):
        arm.speed_l([0.01, 0, 0, 0, 0, 0])
        time.sleep(CONFIG.command_period_s)
    names = control.names()
    sent = [i for i, name in enumerate(names) if name == "speedL"]
    assert len(sent) == 5
    assert all(names[i + 1] == "kickWatchdog" for i in sent)


def test_a_stall_of_a_few_periods_stops_the_arm(rig):
    arm, control, robot = rig
    start = position(robot)
    arm.speed_l([0.1, 0, 0, 0, 0, 0])  # then the control PC stalls: no more commands
    time.sleep(0.5)
    travel = float(np.linalg.norm(position(robot) - start))
    # the watchdog allows 5 periods of 1/60 s at most 0.1 m/s, then the program stop decelerates
    bound = 0.1 * CONFIG.watchdog_periods * CONFIG.command_period_s + 0.1 ** 2 / (2 * 4.0)
    assert 0 < travel < bound
    assert robot.watchdog_expiries == 1 and robot.at_rest() and not robot.program_running
    assert "control script is not running" in arm.fault()
    n = len(speed_ls(control))
    with pytest.raises(ArmFaultError, match="speed_l refused: the ur_rtde control script is not running"):
        arm.speed_l([0.1, 0, 0, 0, 0, 0])
    assert len(speed_ls(control)) == n  # nothing was sent


def test_a_loop_that_keeps_ticking_keeps_the_arm_moving(rig):
    arm, _, robot = rig
    start = position(robot)
    for _ in range(20):
        arm.speed_l([0.02, 0, 0, 0, 0, 0])
        time.sleep(CONFIG.command_period_s)
    assert robot.program_running and robot.watchdog_expiries == 0
    assert position(robot)[0] > start[0]
    arm.stop()
    assert robot.at_rest()


def test_an_arm_at_rest_keeps_its_script_while_nothing_is_commanded(rig):
    arm, control, robot = rig
    arm.speed_l([0.05, 0, 0, 0, 0, 0])
    arm.stop()
    time.sleep(0.5)  # six watchdog windows with no command from anyone but the owner thread
    assert robot.program_running and robot.watchdog_expiries == 0
    assert control.names().count("kickWatchdog") > 10
    arm.speed_l([0.01, 0, 0, 0, 0, 0])  # and it accepts motion again
    arm.stop()


def test_a_blocking_move_l_longer_than_the_watchdog_window_completes(rig):
    arm, control, robot = rig
    target = [0.45, 0.02, 0.3, 0.0, 3.14, 0.0]  # 54 mm at 0.1 m/s: about 0.5 s
    arm.move_l(target, speed=0.1)
    np.testing.assert_allclose(robot.pose, target, atol=1e-9)
    assert robot.program_running and robot.watchdog_expiries == 0
    assert [c[1][3] for c in control.calls if c[0] == "moveL"] == [True]  # run asynchronously, watched
    assert not arm.moving()


# ---- one owner ---------------------------------------------------------------------------------

def test_a_second_threads_commands_never_interleave_with_the_loops(rig):
    arm, control, robot = rig
    errors = []

    def loop():
        try:
            for i in range(60):
                arm.speed_l([0.02 * (-1) ** (i // 10), 0, 0, 0, 0, 0])
                time.sleep(CONFIG.command_period_s)
        except HardwareError as exc:
            errors.append(exc)

    thread = threading.Thread(target=loop, name="control-loop")
    thread.start()
    while thread.is_alive():  # another thread stops, asks and describes meanwhile
        arm.stop()
        arm.moving()
        arm.describe()
        time.sleep(0.01)
    thread.join()
    assert errors == []
    assert control.interleaved == []
    assert {who for _, _, who in control.calls} == {f"ur5-control {IP}"}


def test_speed_l_during_a_move_l_is_refused_by_name(rig):
    arm, control, robot = rig
    arm.move_l([0.3, 0.0, 0.3, 0.0, 3.14, 0.0], speed=0.1, asynchronous=True)
    assert arm.moving()
    with pytest.raises(HardwareError, match="a move_l is under way"):
        arm.speed_l([0.01, 0, 0, 0, 0, 0])
    assert speed_ls(control) == []
    arm.stop()  # ends the move: stopL, then at rest
    assert "stopL" in control.names() and robot.at_rest() and not arm.moving()


def test_moving_follows_an_asynchronous_move_to_its_end(rig):
    arm, _, robot = rig
    target = [0.4, 0.03, 0.32, 0.0, 3.14, 0.0]
    arm.move_l(target, speed=0.1, asynchronous=True)
    assert arm.moving()
    assert wait_for(lambda: not arm.moving())
    np.testing.assert_allclose(robot.pose, target, atol=1e-9)


# ---- faults and recovery -----------------------------------------------------------------------

FAULTS = {
    "emergency stop": lambda robot, receive: robot.emergency_stop(),
    "protective stop": lambda robot, receive: robot.protective_stop(),
    "safety mode SAFEGUARD_STOP": lambda robot, receive: setattr(robot, "safety_mode", 5),
    "robot mode POWER_OFF": lambda robot, receive: setattr(robot, "robot_mode", ROBOT_POWER_OFF),
    "control script is not running": lambda robot, receive: robot._program_stop("the pendant's stop"),
    "receive connection is lost": lambda robot, receive: setattr(receive, "connected", False),
}


@pytest.mark.parametrize("reason", sorted(FAULTS))
def test_fault_reports_each_condition_and_motion_is_refused(rig, reason):
    arm, control, robot = rig
    assert arm.fault() == ""
    FAULTS[reason](robot, arm._receive)
    assert reason in arm.fault() and IP not in arm.fault()
    n = len(speed_ls(control))
    with pytest.raises(ArmFaultError, match=reason) as err:
        arm.speed_l([0.01, 0, 0, 0, 0, 0])
    assert IP in str(err.value)
    with pytest.raises(ArmFaultError, match=reason):
        arm.move_l([0.3, 0.0, 0.3, 0.0, 3.14, 0.0])
    assert len(speed_ls(control)) == n and "moveL" not in control.names()


def test_the_script_is_reuploaded_after_a_protective_stop_the_operator_cleared(rig):
    arm, control, robot = rig
    arm.speed_l([0.05, 0, 0, 0, 0, 0])
    robot.protective_stop()
    with pytest.raises(ArmFaultError, match="protective stop"):
        arm.speed_l([0.05, 0, 0, 0, 0, 0])
    assert not robot.program_running and robot.uploads == 1
    robot.unlock_protective_stop()
    assert arm.fault() == ""
    assert robot.uploads == 2 and robot.program_running
    assert robot.watchdog_hz == pytest.approx(CONFIG.watchdog_min_frequency_hz)  # set again
    assert control.names().count("reuploadScript") == 1
    arm.speed_l([0.01, 0, 0, 0, 0, 0])
    arm.stop()
    assert robot.program_stops == ["protective stop"]


def test_a_script_that_outlives_a_protective_stop_is_not_reuploaded(rig):
    arm, _, robot = rig
    robot.protective_stop(ends_program=False)
    assert "protective stop" in arm.fault()
    robot.unlock_protective_stop()
    assert arm.fault() == "" and robot.uploads == 1
    arm.speed_l([0.01, 0, 0, 0, 0, 0])
    assert wait_for(lambda: not robot.program_running)  # a later stall: the watchdog's, not re-uploaded
    assert "reupload_script()" in arm.fault() and robot.uploads == 1


def test_a_script_the_watchdog_stopped_is_reuploaded_only_when_asked(rig):
    arm, control, robot = rig
    arm.speed_l([0.05, 0, 0, 0, 0, 0])
    assert wait_for(lambda: not robot.program_running)  # the stall
    assert "reupload_script()" in arm.fault()
    assert robot.uploads == 1
    arm.reupload_script()
    assert robot.program_running and robot.uploads == 2 and arm.fault() == ""
    assert robot.watchdog_hz == pytest.approx(CONFIG.watchdog_min_frequency_hz)


def test_after_an_emergency_stop_the_robot_mode_is_named_until_powered_on(rig):
    arm, _, robot = rig
    robot.emergency_stop()
    robot.release_emergency_stop()
    assert "robot mode POWER_OFF" in arm.fault()
    with pytest.raises(ArmFaultError, match="POWER_OFF"):
        arm.reupload_script()
    robot.power_on()
    assert "control script is not running" in arm.fault()  # an e-stop is not re-uploaded by itself
    arm.reupload_script()
    assert arm.fault() == ""


def test_describe_names_the_modes(rig):
    arm, _, robot = rig
    info = arm.describe()
    assert info["safety_mode"] == "NORMAL" and info["robot_mode"] == "RUNNING"
    assert info["script_running"] is True and info["fault"] == ""
    assert info["protective_stopped"] is False and info["emergency_stopped"] is False
    np.testing.assert_allclose(info["tcp_pose"], START, atol=1e-5)
    robot.protective_stop()
    info = arm.describe()
    assert info["safety_mode"] == "PROTECTIVE_STOP" and info["protective_stopped"] is True
    assert info["script_running"] is False and "protective stop" in info["fault"]


# ---- stop --------------------------------------------------------------------------------------

def test_stop_decelerates_to_rest_and_ends_speed_mode(rig):
    arm, control, robot = rig
    for _ in range(20):  # a third of a second of control ticks: the arm reaches 0.1 m/s
        arm.speed_l([0.1, 0, 0, 0, 0, 0])
        time.sleep(CONFIG.command_period_s)
    assert np.linalg.norm(robot.velocity[:3]) > 0.05
    arm.stop()
    assert robot.at_rest() and robot.program_running
    names = control.names()
    assert names.count("speedStop") == 1 and np.allclose(speed_ls(control)[-1], 0)
    arm.stop()  # at rest already: nothing more than a kick
    assert control.names().count("speedStop") == 1


def test_stop_raises_when_the_controller_does_not_take_it(rig):
    arm, control, robot = rig
    robot.watchdog_hz = 1e-3  # this robot's watchdog never fires: only stop() could end the motion
    for _ in range(10):
        arm.speed_l([0.1, 0, 0, 0, 0, 0])
        time.sleep(CONFIG.command_period_s)
    real = control.speedL
    control.speedL = lambda xd, a=0.25, t=0.0: False if not any(xd) else real(xd, a, t)  # stop not taken
    control.speedStop = lambda a=10.0: False
    robot.stopl = lambda decel: None  # and the robot does not slow down either
    with pytest.raises(HardwareError, match=r"stop failed, the arm still moves.*speedL\(0\) refused"):
        arm.stop()
    robot._program_stop("test over")


def test_stop_under_a_protective_stop_trusts_the_safety_system(rig):
    arm, control, robot = rig
    arm.speed_l([0.1, 0, 0, 0, 0, 0])
    robot.protective_stop()
    arm.stop()  # nothing to send; the controller brings the arm to rest
    assert robot.at_rest()
    assert np.allclose(speed_ls(control)[-1], [0.1, 0, 0, 0, 0, 0])


# ---- limits ------------------------------------------------------------------------------------

def test_speed_is_clamped_to_the_configured_max_with_direction_kept(rig):
    arm, control, _ = rig
    arm.speed_l([2.0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(speed_ls(control)[-1], [0.25, 0, 0, 0, 0, 0])
    arm.speed_l([1.2, -1.6, 0, 0, 0, 3.0], acceleration=5.0)  # |v| = 2 m/s, |w| = 3 rad/s
    np.testing.assert_allclose(speed_ls(control)[-1], [0.15, -0.2, 0, 0, 0, 0.5])
    assert [c[1] for c in control.calls if c[0] == "speedL"][-1][1] == 1.0  # acceleration clamped too
    arm.speed_l([0.01, 0.02, 0, 0.1, 0, 0], acceleration=0.3)  # within limits: unchanged
    np.testing.assert_allclose(speed_ls(control)[-1], [0.01, 0.02, 0, 0.1, 0, 0])
    assert [c[1] for c in control.calls if c[0] == "speedL"][-1][1:] == (0.3, 0.0)


def test_speed_l_that_would_leave_the_box_within_one_period_is_refused_by_name(rig):
    arm, control, robot = rig
    robot.pose[:3] = [0.598, 0.0, 0.3]
    # 0.25 m/s for 1/60 s reaches x = 0.6022 > 0.6
    with pytest.raises(WorkspaceError, match=r"would leave the workspace box x \[-0.6, 0.6\].* on x within "
                                             r"one period \(16.7 ms\)") as err:
        arm.speed_l([0.25, 0, 0, 0, 0, 0])
    assert IP in str(err.value)
    assert speed_ls(control) == []
    arm.speed_l([0.1, 0, 0, 0, 0, 0])  # 0.5998: inside
    arm.speed_l([-0.25, 0.05, 0, 0, 0, 0])  # inward: fine
    robot.pose[2] = 0.051
    with pytest.raises(WorkspaceError, match="on z"):
        arm.speed_l([0, 0, -0.1, 0, 0, 0])
    assert robot.at_rest()  # the arm was moving: refusing stopped it


def test_move_l_outside_the_workspace_raises_before_anything_is_sent(rig):
    arm, control, _ = rig
    with pytest.raises(WorkspaceError) as err:
        arm.move_l([0.9, 0.0, 0.3, 0, 3.14, 0])
    message = str(err.value)
    assert IP in message and "0.9" in message and "x [-0.6, 0.6]" in message
    assert "moveL" not in control.names()


def test_move_l_clamps_its_speed(rig):
    arm, control, _ = rig
    target = [0.3, 0.1, 0.4, 0.0, 3.0, 0.1]
    arm.move_l(target, speed=3.0, acceleration=0.4, asynchronous=True)
    assert [c[1] for c in control.calls if c[0] == "moveL"] == [(target, 0.25, 0.4, True)]
    arm.stop()


def test_tcp_pose_and_rotation_from_a_rotation_vector(rig):
    arm, _, robot = rig
    rotvec = [0.3, -1.2, 2.0]
    robot.pose = np.array([0.1, -0.2, 0.5, *rotvec])
    pose = arm.tcp_pose()
    assert isinstance(pose, np.ndarray) and pose.shape == (6,)
    np.testing.assert_allclose(pose, [0.1, -0.2, 0.5, *rotvec])
    expected = Rotation.from_rotvec(rotvec).as_matrix()
    np.testing.assert_allclose(arm.tcp_rotation().as_matrix(), expected, atol=1e-12)
    assert not np.allclose(Rotation.from_euler("xyz", rotvec).as_matrix(), expected)  # not rpy


def test_close_stops_then_releases():
    robot = FakeUR(pose=START)
    control = robot.control()
    arm = UR5Arm(CONFIG, control=control, receive=robot.receive())
    arm.speed_l([0.05, 0, 0, 0, 0, 0])
    arm.close()
    names = control.names()
    assert names.index("speedStop") < names.index("stopScript") < names.index("disconnect")
    assert robot.at_rest() and not robot.program_running and not control.connected
    arm.close()
    assert control.names().count("disconnect") == 1
    with pytest.raises(HardwareError, match="speed_l after close"):
        arm.speed_l([0.01, 0, 0, 0, 0, 0])
    robot.close()


def test_config_is_validated():
    with pytest.raises(ValueError, match="125"):
        UR5Config(ip=IP, frequency_hz=200)
    with pytest.raises(ValueError, match="both"):
        UR5Config(ip=IP, workspace_min_m=(0, 0, 0))
    with pytest.raises(ValueError, match="min < max"):
        UR5Config(ip=IP, workspace_min_m=(0, 0, 0), workspace_max_m=(1, -1, 1))
    with pytest.raises(ValueError, match="watchdog_periods"):
        UR5Config(ip=IP, watchdog_periods=1)
    with pytest.raises(ValueError, match="command_rate_hz 200 exceeds"):
        UR5Config(ip=IP, command_rate_hz=200)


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


def test_the_mock_arm_describes_itself_and_says_whether_it_moves():
    arm = MockArm(WorldAPI())
    info = arm.describe()
    assert set(info) >= {"name", "tcp_pose", "moving", "fault"} and len(info["tcp_pose"]) == 6
    assert info["moving"] is False
    pose = arm.tcp_pose()
    arm.move_l([pose[0] + 0.01, *pose[1:]], asynchronous=True)
    assert arm.moving() is True
