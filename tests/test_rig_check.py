"""``farm rig-check`` against a real local farm (name server, world service, five sensor nodes with the
shipped models) with the mock hand and arm, on the SoftHand and UR5 adapters (firmware emulator, fake
controller), and each failure it names."""

from __future__ import annotations

import io
import sys

import numpy as np
import pytest
import yaml

from control_pc import rig_check
from control_pc.hardware.base import Arm
from control_pc.launcher import LocalFarm, free_port
from microtac_farm import FINGERS
from tests.helpers import REPO, write_sensor_config

NODE_HZ = 10.0  # enough to see each node's rate; five 60 Hz cameras would load a small machine


@pytest.fixture(scope="module")
def live_farm(tmp_path_factory, recording):
    """A name server, the world service (for the mock hand and arm) and five sensor nodes replaying a
    recording through the shipped models, processed as the live nodes process their frames."""
    tmp = tmp_path_factory.mktemp("rigcheck")
    local = LocalFarm(ns_port=free_port(), log_dir=tmp / "logs")
    try:
        local.start_name_server()
        local.start_world(free_port())
        for f in FINGERS:
            live = yaml.safe_load((REPO / "configs" / "sensors" / "live" / f"{f}.yaml").read_text())
            port = free_port()
            model = {"weights": str(REPO / "weights" / f / "model.pt"), "runtime": "onnx"}
            cfg = write_sensor_config(tmp / f"{f}.yaml", f, recording, port, local.ns_port,
                                      processing=live["processing"], model=model, source={"rate_hz": NODE_HZ})
            local.start_node(str(cfg), port=port, finger=f, wait=False)
        yield local
    finally:
        local.close()


def _check(live_farm, *args, move=False) -> tuple[int, str]:
    out = io.StringIO()
    code = rig_check.run_rig_check(("127.0.0.1", live_farm.ns_port), *args, move=move, wait_s=60.0,
                                   max_age_s=0.5, out=out)
    return code, out.getvalue()


@pytest.mark.slow
def test_rig_check_reports_the_farm_hand_and_arm_and_moves_them_a_little(live_farm, monkeypatch):
    # the world takes the hand's and arm's commands from the controller alone: this run's token
    monkeypatch.setenv("MICROTAC_CONTROL_TOKEN", live_farm.control_token)
    code, text = _check(live_farm, "mock", "mock", move=True)
    assert code == 0, text
    for f in FINGERS:
        row = next(line for line in text.splitlines() if line.strip().startswith(f))
        rate_hz = float(row.split()[2])
        assert 0.5 * NODE_HZ < rate_hz < 1.5 * NODE_HZ and row.rstrip().endswith("ok"), row
    # what each device reports, through describe()
    for key in ("limits_ticks", "position_ticks", "current_ma"):
        assert f"  {key}: " in text, key
    assert "rig-check: farm, hand and arm OK (test moves made)" in text
    # the hand went a few hundred ticks and back; the arm 5 mm up and back
    hand_line = next(line for line in text.splitlines() if line.strip().startswith("reached"))
    reached, back = float(hand_line.split()[1]), float(hand_line.split()[5])
    assert reached == pytest.approx(300, abs=40) and back == pytest.approx(0, abs=40), hand_line
    arm_line = next(line for line in text.splitlines() if line.strip().startswith("rose"))
    assert float(arm_line.split()[1]) == pytest.approx(5.0, abs=1.0), arm_line


class FaultedArm(Arm):
    """An arm that reports a protective stop, and records any motion it is asked for."""

    def __init__(self):
        self.moves = []

    def tcp_pose(self):
        return np.array([0.4, 0.0, 0.3, 0.0, 0.0, 0.0])

    def speed_l(self, velocity, acceleration=0.5, time_s=0.0):
        self.moves.append(("speed_l", velocity))

    def move_l(self, pose, speed=0.1, acceleration=0.5, asynchronous=False):
        self.moves.append(("move_l", pose))

    def stop(self):
        pass

    def fault(self):
        return "protective stop (remove the cause, then unlock it on the teach pendant)"

    def moving(self):
        return False

    def describe(self):
        return {"pose": list(self.tcp_pose()), "safety_mode": "PROTECTIVE_STOP", "robot_mode": "RUNNING"}


def test_an_arm_that_reports_a_fault_is_not_moved():
    arm = FaultedArm()
    report = rig_check.Report(io.StringIO())
    rig_check.check_arm(report, "ur5:10.0.0.2", lambda: arm, True, 0.005, 0.01)
    assert arm.moves == []
    (line,) = report.failures
    assert line.startswith("arm (ur5:10.0.0.2): reports a fault: protective stop") and "not moving it" in line
    assert "safety_mode: PROTECTIVE_STOP" in report.out.getvalue()


@pytest.mark.slow
def test_a_mock_moved_without_the_controllers_token_fails_as_that_device(live_farm, monkeypatch):
    monkeypatch.delenv("MICROTAC_CONTROL_TOKEN", raising=False)
    code, text = _check(live_farm, "mock", "mock", move=True)
    failed = [line for line in text.splitlines() if line.startswith("FAILED ")]
    assert code == 1 and [line.split(" (")[0] for line in failed] == ["FAILED hand", "FAILED arm"], text
    assert all("is the controller's alone" in line for line in failed)


@pytest.mark.slow
def test_each_failure_names_its_device_its_address_and_the_likely_cause(tmp_path):
    ns_port = free_port()  # no name server there
    out = io.StringIO()
    code = rig_check.run_rig_check(("127.0.0.1", ns_port), f"softhand:{tmp_path}/ttyUSB9", "ur5:127.0.0.1",
                                   wait_s=1.0, out=out)
    text = out.getvalue()
    failed = [line for line in text.splitlines() if line.startswith("FAILED ")]
    assert code == 1 and len(failed) == 3, text
    farm, hand, arm = failed
    assert farm.startswith(f"FAILED farm (name server 127.0.0.1:{ns_port}): ")
    assert "is `farm ns` running there?" in farm and "the address is wrong" in farm
    assert hand.startswith(f"FAILED hand (softhand:{tmp_path}/ttyUSB9): serial port {tmp_path}/ttyUSB9 does"
                           " not exist: is the hand's USB-RS485 adapter plugged in")
    try:
        import rtde_control  # noqa: F401
    except ImportError:
        assert arm.startswith("FAILED arm (ur5:127.0.0.1): ur_rtde is not installed") and "[rig]" in arm
    else:
        assert arm.startswith("FAILED arm (ur5:127.0.0.1): nothing answers at 127.0.0.1:30004 (RTDE)")
        assert "and 127.0.0.1 its address" in arm
    # a mock hand or arm needs the simulated world of that name server, and says so
    out = io.StringIO()
    assert rig_check.run_rig_check(("127.0.0.1", ns_port), "mock", "mock", wait_s=1.0, out=out) == 1
    assert f"FAILED hand (mock): a mock needs the simulated world (`farm world`) registered in the name" \
           f" server at 127.0.0.1:{ns_port}" in out.getvalue()


def test_rig_check_moves_the_softhand_adapter_on_the_firmware_emulator_and_writes_no_parameter():
    from tests.softhand_emulator import SoftHandEmulator

    with SoftHandEmulator(limits_ticks=(0, 16000)) as emu:
        emu.position_ticks = 2000
        spec = f"softhand:{emu.port}"
        report = rig_check.Report(io.StringIO())
        rig_check.check_hand(report, spec, lambda: rig_check.open_hand(spec, world=lambda: None), True, 300)
        text = report.out.getvalue()
        assert report.failures == [], text
        assert "limits_ticks: [0, 16000]" in text and "position_ticks: 2000" in text
        reached = next(line for line in text.splitlines() if line.strip().startswith("reached"))
        assert float(reached.split()[1]) == pytest.approx(2300, abs=30), reached
        assert float(reached.split()[5]) == pytest.approx(2000, abs=30), reached
        assert emu.param_writes == [] and emu.stores == 0  # a bring-up never writes the device


@pytest.fixture
def fake_ur5():
    """The UR5 adapter on a fake controller that behaves as ur_rtde's control script does."""
    from fake_rtde import FakeUR  # tests/ is on sys.path under pytest

    from control_pc.hardware.ur5 import UR5Arm, UR5Config

    robot = FakeUR(pose=[0.4, 0.0, 0.3, 0.0, 3.14, 0.0])
    yield robot, lambda: UR5Arm(UR5Config(ip="10.0.0.5"), control=robot.control(), receive=robot.receive())
    robot.close()


def test_rig_check_moves_the_ur5_adapter_5_mm_up_and_back(fake_ur5):
    robot, opener = fake_ur5
    report = rig_check.Report(io.StringIO())
    rig_check.check_arm(report, "ur5:10.0.0.5", opener, True, 0.005, 0.01)
    text = report.out.getvalue()
    assert report.failures == [], text
    assert "safety_mode: NORMAL" in text and "robot_mode: RUNNING" in text and "fault: none" in text
    rose = next(line for line in text.splitlines() if line.strip().startswith("rose"))
    assert float(rose.split()[1]) == pytest.approx(5.0, abs=0.2), rose
    assert np.allclose(robot.receive().getActualTCPPose()[:3], [0.4, 0.0, 0.3], atol=2e-4)


def test_rig_check_does_not_move_a_protective_stopped_ur5(fake_ur5):
    robot, opener = fake_ur5

    def open_then_stop():  # the arm stops (a bump) after the adapter has started
        arm = opener()
        robot.protective_stop()
        return arm

    report = rig_check.Report(io.StringIO())
    rig_check.check_arm(report, "ur5:10.0.0.5", open_then_stop, True, 0.005, 0.01)
    (line,) = report.failures
    assert line.startswith("arm (ur5:10.0.0.5): reports a fault: protective stop") and "not moving it" in line
    assert "safety_mode: PROTECTIVE_STOP" in report.out.getvalue()
    assert np.allclose(robot.receive().getActualTCPPose()[:3], [0.4, 0.0, 0.3], atol=1e-9)
    # stopped before the adapter starts: it refuses to start, and the check says so for that arm
    report = rig_check.Report(io.StringIO())
    rig_check.check_arm(report, "ur5:10.0.0.5", opener, True, 0.005, 0.01)
    (line,) = report.failures
    assert line.startswith("arm (ur5:10.0.0.5): arm at 10.0.0.5: setWatchdog") and "refused" in line


def test_without_ur_rtde_the_arm_check_says_to_install_the_rig_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "rtde_control", None)  # import rtde_control raises ImportError
    with pytest.raises(rig_check.CheckFailed, match=r"ur_rtde is not installed.*install the rig extra"):
        rig_check.open_arm("ur5:10.0.0.2", world=lambda: None)


def test_a_bad_device_spec_and_a_too_large_test_move_are_refused():
    with pytest.raises(rig_check.CheckFailed, match=r"--hand 'softhand': expected softhand:<serial port>"):
        rig_check.open_hand("softhand", world=lambda: None)
    with pytest.raises(rig_check.CheckFailed, match=r"--arm 'ur3:1.2.3.4': expected ur5:<ip> or mock"):
        rig_check.open_arm("ur3:1.2.3.4", world=lambda: None)
    with pytest.raises(rig_check.FarmError, match="a test move is under 20 mm"):
        rig_check.run_rig_check(("127.0.0.1", 1), "mock", "mock", arm_step_m=0.05, out=io.StringIO())
