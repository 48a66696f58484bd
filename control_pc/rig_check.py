"""``farm rig-check``: the bring-up a person runs first on the rig.

It connects to the farm (through its name server), the hand and the arm, and prints what each
reports: the sensor nodes with their rates and reading ages, the hand's limits, position and
current, the arm's pose, safety mode and robot mode. With ``--move`` it then makes a small, slow
test move of each (the hand a few hundred ticks and back, the arm a few mm up and back), and
refuses to move a device that reports a fault. Every failure names the device, its address and
the likely cause; the other devices are still checked, and the command exits 1 with one line per
failed device.

Examples::

    farm rig-check --ns 10.0.0.1:9090 --hand softhand:/dev/ttyUSB0 --arm ur5:10.0.0.2
    farm rig-check --ns 10.0.0.1:9090 --hand softhand:/dev/ttyUSB0 --arm ur5:10.0.0.2 --move
    farm rig-check --ns 127.0.0.1:9090 --hand mock --arm mock --move   # the simulated world's
"""

from __future__ import annotations

import logging
import os
import socket
import time
from dataclasses import dataclass, field
from typing import Callable, Optional, TextIO

import numpy as np
from Pyro5.errors import PyroError

from microtac_farm import FINGERS
from microtac_farm.common.errors import FarmError

log = logging.getLogger(__name__)

#: the RTDE port a UR controller listens on (ur_rtde's receive and control interfaces use it)
RTDE_PORT = 30004


class CheckFailed(FarmError):
    """One device failed its check; the message names the device, its address and the likely cause."""


@dataclass
class Report:
    """What the check found: printed lines and one line per failed device."""

    out: TextIO
    failures: list[str] = field(default_factory=list)

    def say(self, text: str = "") -> None:
        self.out.write(text + "\n")
        self.out.flush()

    def fail(self, device: str, address: str, why: str) -> None:
        line = f"{device} ({address}): {why}"
        self.failures.append(line)
        self.say(f"  FAILED: {why}")


# -- the farm -------------------------------------------------------------------------------------
def check_farm(report: Report, ns_host: str, ns_port: int, wait_s: float, max_age_s: float = 0.1) -> None:
    from control_pc.farm.client import SensorFarm
    from control_pc.status import format_table

    address = f"name server {ns_host}:{ns_port}"
    report.say(f"== farm: {address}")
    with SensorFarm(ns_host, ns_port, stale_after_s=max_age_s) as farm:
        if farm.ns_error:
            report.fail("farm", address, f"{farm.ns_error} If it is, the address is wrong: give --ns the"
                        " host and port that `farm ns` listens on.")
            return
        farm.wait_for(FINGERS, timeout_s=wait_s)
        time.sleep(min(1.0, wait_s))  # a second of arrivals for the rates
        statuses = farm.status()
    for line in format_table(statuses).splitlines():
        report.say("  " + line)
    by_finger = {s.finger: s for s in statuses}
    problems = []
    for f in FINGERS:
        s = by_finger.get(f)
        if s is None:
            problems.append(f"'{f}' is not registered (is its sensor node running and pointed at"
                            f" {ns_host}:{ns_port}?)")
        elif s.stale:
            problems.append(f"'{f}' at {s.address} is stale: {s.reason}")
        elif s.reading is not None and not s.reading.has_predictions:
            problems.append(f"'{f}' at {s.address} runs no model (the experiments need its forces;"
                            " give its config a model)")
    if problems:
        report.fail("farm", address, "; ".join(problems))


# -- the hand -------------------------------------------------------------------------------------
def _serial_problem(port: str) -> Optional[str]:
    """Why the serial port cannot be opened, where the file system says (None: it may open)."""
    if not os.path.exists(port):
        return (f"serial port {port} does not exist: is the hand's USB-RS485 adapter plugged in, and is"
                " this its name (ls /dev/ttyUSB* /dev/serial/by-id/)?")
    if not os.access(port, os.R_OK | os.W_OK):
        return (f"no permission to open {port}: add this user to its group (usually dialout:"
                " sudo usermod -aG dialout $USER, then log in again)")
    return None


def open_hand(spec: str, world: Callable[[], object]):
    """``mock`` (the simulated world's hand) or ``softhand:PORT``; CheckFailed with the cause."""
    from control_pc.hardware.base import HardwareError

    if spec == "mock":
        from control_pc.hardware.mock import MockHand

        return MockHand(world())
    kind, _, port = spec.partition(":")
    if kind != "softhand" or not port:
        raise CheckFailed(f"--hand {spec!r}: expected softhand:<serial port> or mock")
    problem = _serial_problem(port)
    if problem:
        raise CheckFailed(problem)
    from control_pc.hardware.softhand import SoftHand, SoftHandConfig

    try:
        return SoftHand(SoftHandConfig(port=port))
    except (HardwareError, ValueError) as exc:
        raise CheckFailed(f"{exc} (is the hand powered and its cable in, at the right baud rate?)") from exc


def check_hand(report: Report, spec: str, opener: Callable[[], object], move: bool, step_ticks: int) -> None:
    """Open the hand (``opener``), print what it reports, and with ``move`` test-move it."""
    from control_pc.hardware.base import HardwareError

    report.say(f"== hand: {spec}")
    try:
        hand = opener()
    except (FarmError, PyroError, OSError, ValueError) as exc:
        report.fail("hand", spec, str(exc))
        return
    try:
        info = hand.describe()
        fault = str(info.get("fault") or "")
        _print_mapping(report, {k: v for k, v in info.items() if k != "fault"})
        if "fault" in info:
            report.say(f"  fault: {fault or 'none'}")
        if fault:
            report.fail("hand", spec, f"reports a fault: {fault}" + (": not moving it" if move else ""))
        elif move:
            _move_hand(report, hand, step_ticks)
    except (FarmError, PyroError, OSError, ValueError) as exc:
        report.fail("hand", spec, str(exc))
    finally:
        try:
            hand.close()
        except HardwareError as exc:
            report.fail("hand", spec, f"closing it: {exc}")


def _ramp(set_point: Callable[[float], object], start: float, end: float, rate_per_s: float,
          dt_s: float = 0.02) -> None:
    """Step a position reference from ``start`` to ``end`` at ``rate_per_s`` (a slow move)."""
    n = max(1, int(np.ceil(abs(end - start) / (rate_per_s * dt_s))))
    for i in range(1, n + 1):
        set_point(start + (end - start) * i / n)
        time.sleep(dt_s)


def _settle(read: Callable[[], float], target: float, tolerance: float, timeout_s: float) -> float:
    deadline = time.monotonic() + timeout_s
    got = read()
    while abs(got - target) > tolerance and time.monotonic() < deadline:
        time.sleep(0.02)
        got = read()
    return got


def _move_hand(report: Report, hand, step_ticks: int, rate_ticks_s: float = 500.0) -> None:
    lo, hi = hand.limits_ticks
    hand.activate()
    try:
        start = float(hand.position_ticks())
        target = start + step_ticks if start + step_ticks <= hi else start - step_ticks
        target = float(hand.clamp(target))
        report.say(f"  test move: {start:.0f} -> {target:.0f} ticks and back, {rate_ticks_s:.0f} ticks/s")
        _ramp(hand.set_position, start, target, rate_ticks_s)
        reached = _settle(hand.position_ticks, target, 0.1 * step_ticks, 3.0)
        _ramp(hand.set_position, target, start, rate_ticks_s)
        back = _settle(hand.position_ticks, start, 0.1 * step_ticks, 3.0)
        report.say(f"  reached {reached:.0f} ticks, back at {back:.0f} (current {hand.current_ma()} mA)")
        if abs(reached - start) < 0.5 * abs(target - start):
            raise CheckFailed(f"the motor did not follow (asked for {target:.0f} ticks, it stayed at"
                              f" {reached:.0f}): is the hand's motor supply on?")
    finally:
        hand.deactivate()


# -- the arm --------------------------------------------------------------------------------------
def _rtde_reachable(ip: str, timeout_s: float = 2.0) -> Optional[str]:
    """Why nothing answers on the arm's RTDE port (None: something does)."""
    try:
        with socket.create_connection((ip, RTDE_PORT), timeout=timeout_s):
            return None
    except OSError as exc:
        return (f"nothing answers at {ip}:{RTDE_PORT} (RTDE) ({exc}): is the robot switched on and booted,"
                f" the network cable in, and {ip} its address (Settings > System > Network on the pendant)?")


def open_arm(spec: str, world: Callable[[], object]):
    """``mock`` (the simulated world's arm) or ``ur5:IP``; CheckFailed with the cause."""
    from control_pc.hardware.base import ArmFaultError, HardwareError

    if spec == "mock":
        from control_pc.hardware.mock import MockArm

        return MockArm(world())
    kind, _, ip = spec.partition(":")
    if kind != "ur5" or not ip:
        raise CheckFailed(f"--arm {spec!r}: expected ur5:<ip> or mock")
    try:
        import rtde_control  # noqa: F401 - only whether it is there
        import rtde_receive  # noqa: F401
    except ImportError as exc:
        raise CheckFailed("ur_rtde is not installed on this machine: install the rig extra (pip install"
                          " 'microtac-farm[rig]', or pip install '.[rig]' in the project)") from exc
    unreachable = _rtde_reachable(ip)
    if unreachable:
        raise CheckFailed(unreachable)
    from control_pc.hardware.ur5 import UR5Arm, UR5Config

    try:
        return UR5Arm(UR5Config(ip=ip))
    except ArmFaultError as exc:
        raise CheckFailed(f"the robot refuses motion ({exc}): clear the stop on the pendant (a protective"
                          " stop: remove its cause, then unlock it), then check again") from exc
    except (HardwareError, ValueError) as exc:
        raise CheckFailed(f"the robot answers at {ip} but its RTDE interfaces did not start ({exc}): is it"
                          " in Remote Control mode (e-Series), powered on with its brakes released, and no"
                          " other program (or RTDE client) holding it?") from exc


def check_arm(report: Report, spec: str, opener: Callable[[], object], move: bool, step_m: float,
              speed_m_s: float) -> None:
    """Open the arm (``opener``), print what it reports, and with ``move`` test-move it, never one
    that reports a fault."""
    from control_pc.hardware.base import HardwareError

    report.say(f"== arm: {spec}")
    try:
        arm = opener()
    except (FarmError, PyroError, OSError, ValueError) as exc:
        report.fail("arm", spec, str(exc))
        return
    try:
        _print_mapping(report, {k: v for k, v in arm.describe().items() if k != "fault"})
        fault = arm.fault()
        report.say(f"  fault: {fault or 'none'}")
        if fault:
            report.fail("arm", spec, f"reports a fault: {fault}" + (": not moving it" if move else ""))
        elif move:
            _move_arm(report, arm, step_m, speed_m_s)
    except (FarmError, PyroError, OSError, ValueError) as exc:
        report.fail("arm", spec, str(exc))
    finally:
        try:
            arm.close()
        except HardwareError as exc:
            report.fail("arm", spec, f"closing it: {exc}")


def _move_arm(report: Report, arm, step_m: float, speed_m_s: float) -> None:
    start = np.asarray(arm.tcp_pose(), float)
    up = start.copy()
    up[2] += step_m
    report.say(f"  test move: {step_m * 1000:.0f} mm up (base z) and back at {speed_m_s * 1000:.0f} mm/s")
    arm.move_l(list(up), speed=speed_m_s, acceleration=0.1)
    reached = np.asarray(arm.tcp_pose(), float)
    arm.move_l(list(start), speed=speed_m_s, acceleration=0.1)
    back = np.asarray(arm.tcp_pose(), float)
    rose_mm = (reached[2] - start[2]) * 1000.0
    off_mm = float(np.linalg.norm(back[:3] - start[:3])) * 1000.0
    report.say(f"  rose {rose_mm:.1f} mm, back within {off_mm:.2f} mm of the start")
    if abs(rose_mm - step_m * 1000.0) > 0.5 * step_m * 1000.0 or off_mm > 0.5 * step_m * 1000.0:
        raise CheckFailed(f"the arm did not follow the test move (rose {rose_mm:.1f} of"
                          f" {step_m * 1000:.0f} mm, ended {off_mm:.1f} mm from the start): check the"
                          " pendant for a stop or a speed slider below 100 %")


# -- the command ----------------------------------------------------------------------------------
def _print_mapping(report: Report, info: dict) -> None:
    for key, value in info.items():
        if isinstance(value, (list, tuple, np.ndarray)) and len(value) and isinstance(value[0], float):
            value = "[" + ", ".join(f"{float(v):.4f}" for v in value) + "]"
        report.say(f"  {key}: {value}")


def run_rig_check(ns: tuple[str, int], hand: str, arm: str, move: bool = False, wait_s: float = 3.0,
                  hand_step_ticks: int = 300, arm_step_m: float = 0.005, arm_speed_m_s: float = 0.01,
                  max_age_s: float = 0.1, out: Optional[TextIO] = None) -> int:
    """Check the farm, the hand and the arm; 0 when all passed, 1 (and one line each) when not."""
    import sys

    if not 0 < hand_step_ticks <= 1000:
        raise FarmError(f"--hand-step {hand_step_ticks} ticks: a test move is 1 to 1000 ticks")
    if not 0 < arm_step_m <= 0.02:
        raise FarmError(f"--arm-step {arm_step_m * 1000:g} mm: a test move is under 20 mm")
    if not 0 < arm_speed_m_s <= 0.05:
        raise FarmError(f"--arm-speed {arm_speed_m_s * 1000:g} mm/s: a test move is at most 50 mm/s")
    report = Report(out if out is not None else sys.stdout)
    host, port = ns
    worlds: dict = {}

    def world():
        """The simulated world of the farm's name server (for a mock hand or arm), found once."""
        if not worlds:
            from microtac_farm.sim.world.service import WorldClient, find_world

            try:
                worlds["client"] = WorldClient(find_world(host, port, timeout_s=wait_s))
            except FarmError as exc:
                worlds["error"] = CheckFailed(f"a mock needs the simulated world (`farm world`) registered"
                                              f" in the name server at {host}:{port}: {exc}")
        if "error" in worlds:
            raise worlds["error"]
        return worlds["client"]

    check_farm(report, host, port, wait_s, max_age_s)
    check_hand(report, hand, lambda: open_hand(hand, world), move, hand_step_ticks)
    check_arm(report, arm, lambda: open_arm(arm, world), move, arm_step_m, arm_speed_m_s)
    report.say()
    if not report.failures:
        report.say("rig-check: farm, hand and arm OK" + (" (test moves made)" if move else ""))
        return 0
    report.say(f"rig-check: {len(report.failures)} device(s) failed")
    for line in report.failures:
        report.say(f"FAILED {line}")
    return 1


def _host_port(text: str) -> tuple[str, int]:
    import argparse

    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT (e.g. 10.0.0.1:9090)")
    return host, int(port)


def register(subparsers) -> None:
    r = subparsers.add_parser("rig-check", help="bring-up: what the farm, the hand and the arm report;"
                                                " --move makes a small test move of each")
    r.add_argument("--ns", type=_host_port, default=("127.0.0.1", 9090), metavar="HOST:PORT",
                   help="the farm's name server")
    r.add_argument("--hand", required=True, help="softhand:/dev/ttyUSB0, or mock (the simulated world's)")
    r.add_argument("--arm", required=True, help="ur5:10.0.0.2, or mock (the simulated world's)")
    r.add_argument("--move", action="store_true",
                   help="also move each device a little, slowly, and back (never one that reports a fault)")
    r.add_argument("--wait", type=float, default=3.0, help="seconds to wait for the nodes' readings")
    r.add_argument("--max-age-ms", type=float, default=100.0,
                   help="a node's reading older than this is stale (as `farm run --max-age-ms`)")
    r.add_argument("--hand-step", type=int, default=300, help="ticks of the hand's test move (1-1000)")
    r.add_argument("--arm-step-mm", type=float, default=5.0, help="mm of the arm's test move up (under 20)")
    r.add_argument("--arm-speed-mm-s", type=float, default=10.0, help="its speed, mm/s (at most 50)")
    r.add_argument("--tls", default=None, metavar="DIR",
                   help="mutual TLS as the controller, certificates from `farm certs DIR` (the rig's"
                        " name server and nodes refuse a client without them)")
    r.set_defaults(func=_cmd)


def _cmd(a) -> int:
    if a.tls:
        from microtac_farm.node.security import enable_tls

        enable_tls(a.tls, "controller")
    return run_rig_check(a.ns, a.hand, a.arm, a.move, a.wait, a.hand_step, a.arm_step_mm / 1000.0,
                         a.arm_speed_mm_s / 1000.0, a.max_age_ms / 1000.0)
