"""How far the UR5 travels when the control PC stalls: one ``speed_l(0.1 m/s)``, then nothing for 1 s.

Runs ``UR5Arm`` against the fake UR controller of ``tests/fake_rtde.py`` (which re-issues speedL as
ur_rtde's control script does and stops only when the watchdog expires). ``--adapter FILE`` loads
another version of ``control_pc/hardware/ur5.py`` instead (e.g. one from ``git show``).

Run::

    .venv/bin/python benchmarks/bench_ur5_stall.py [--rounds 3] [--stall-s 1.0] [--adapter FILE]
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from fake_rtde import FakeUR  # noqa: E402 - tests/ is put on the path just above


def load_adapter(path: str | None):
    if path is None:
        from control_pc.hardware import ur5

        return ur5
    spec = importlib.util.spec_from_file_location("ur5_under_test", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["ur5_under_test"] = module
    spec.loader.exec_module(module)
    missing = sorted(module.UR5Arm.__abstractmethods__)  # an older adapter lacks later Arm methods
    if missing:
        def absent(self, *args, **kwargs):
            raise NotImplementedError(f"this adapter has none of {missing}")

        module.UR5Arm = type("UR5Arm", (module.UR5Arm,), dict.fromkeys(missing, absent))
    return module


def one_stall(ur5, stall_s: float, speed_m_s: float) -> tuple[float, float, list[str]]:
    robot = FakeUR()
    receive = robot.receive()
    arm = ur5.UR5Arm(ur5.UR5Config(ip="fake"), control=robot.control(), receive=receive)
    try:
        time.sleep(0.2)
        start = np.array(receive.getActualTCPPose()[:3])
        arm.speed_l([speed_m_s, 0, 0, 0, 0, 0])  # one control tick (acceleration 0.5 m/s^2, the default)
        time.sleep(stall_s)  # then the control PC stalls
        travel = float(np.linalg.norm(np.array(receive.getActualTCPPose()[:3]) - start))
        still = float(np.linalg.norm(receive.getActualTCPSpeed()[:3]))
        return travel, still, list(robot.program_stops)
    finally:
        robot.watchdog_hz = None
        try:
            arm.stop()
        except Exception as exc:  # noqa: BLE001 - a benchmark reports how the adapter ended, whatever it was
            print(f"  stop after the stall: {type(exc).__name__}: {exc}")
        robot.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--stall-s", type=float, default=1.0)
    ap.add_argument("--speed", type=float, default=0.1, help="m/s along x")
    ap.add_argument("--adapter", help="another ur5.py to measure")
    args = ap.parse_args()
    ur5 = load_adapter(args.adapter)
    print(f"adapter {args.adapter or ur5.__file__}: speed_l({args.speed} m/s), "
          f"then a {args.stall_s:g} s stall")
    travels = []
    for i in range(args.rounds):
        travel, still, stops = one_stall(ur5, args.stall_s, args.speed)
        travels.append(travel)
        print(f"  round {i}: travel {travel * 1e3:.1f} mm, speed at the end {still:.3f} m/s, "
              f"program stops {stops or 'none'}")
    print(f"travel: mean {np.mean(travels) * 1e3:.1f} mm, max {np.max(travels) * 1e3:.1f} mm")


if __name__ == "__main__":
    main()
