"""The control loop's period and jitter with five live sensor nodes, in real time.

A name server, the world service and five sensor nodes rendering the world's contacts with the twin
(optionally with their models), the farm client, and the control loop at 60 Hz on the mock hand:
the gentle grasp, then a held grasp. Prints the loop's CycleTimer statistics and the readings' ages.

Run::

    .venv/bin/python benchmarks/bench_control_loop.py [--seconds 20] [--model]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from control_pc.control.adapters import GentleGraspStep, HoldStep
from control_pc.control.loop import ControlLoop, LoopConfig
from control_pc.controllers import GentleGrasp, load_gains
from control_pc.farm.client import SensorFarm
from control_pc.hardware.mock import MockArm, MockHand
from control_pc.launcher import LocalFarm, free_port
from microtac_farm import FINGERS
from microtac_farm.node.security import controller_proxy
from microtac_farm.sim.world.service import WorldClient, find_world

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--model", action="store_true", help="run the shipped models on the nodes"
                    " (as their configs say; without it the nodes run SSIM only)")
    args = ap.parse_args()
    ns_port, world_port = free_port(), free_port()
    ages, records = [], []
    with tempfile.TemporaryDirectory() as tmp, LocalFarm(ns_port=ns_port, log_dir=Path(tmp)) as local:
        local.start_name_server()
        local.start_world(world_port)
        ports = {}
        for f in FINGERS:
            ports[f] = free_port()
            overrides = {"source.world.ns_port": ns_port}
            if not args.model:
                overrides["model"] = None
            local.start_node(str(REPO / "configs/sensors/live" / f"{f}.yaml"), port=ports[f], finger=f,
                             wait=False, overrides=overrides)
        with SensorFarm("127.0.0.1", ns_port, stale_after_s=0.1) as farm:
            assert farm.wait_for(FINGERS, timeout_s=60), [s.reason for s in farm.status()]
            for f, port in ports.items():
                with controller_proxy(f"PYRO:microtac.sensor.{f}@127.0.0.1:{port}", local.control_token) as p:
                    p.capture_reference()
            world = WorldClient(find_world("127.0.0.1", ns_port), token=local.control_token)  # per thread
            hand, arm = MockHand(world), MockArm(world)
            hand.activate()
            hand.set_position(7050)
            time.sleep(1.0)
            gains = load_gains()

            def on_tick(r):
                records.append((r.time_s, r.compute_ms, bool(r.stale)))
                if r.inputs is not None:
                    ages.extend(rd.age_s(r.time_s) * 1e3 for rd in r.inputs.readings.values())

            loop = ControlLoop(farm, hand, arm, GentleGraspStep(GentleGrasp(gains.gentle, hand.limits_ticks)),
                               LoopConfig(rate_hz=60.0), on_tick=on_tick)
            loop.start()
            t0 = time.monotonic()
            established = loop.done.wait(args.seconds)
            loop.set_controller(HoldStep())
            time.sleep(max(0.0, args.seconds - (time.monotonic() - t0)))
            loop.stop()
            if loop.error is not None:
                raise SystemExit(f"the control loop stopped: {loop.error}")
            stats = loop.timer.stats()
            truth = world.truth()
    compute = np.array([c for _, c, _ in records])
    out = {**stats, "gentle_grasp_established": established, "grasp_force_n": truth["fz_sum_n"],
           "stale_ticks": int(sum(s for *_, s in records)), "tick_compute_p50_ms": float(np.median(compute)),
           "tick_compute_p99_ms": float(np.percentile(compute, 99)),
           "reading_age_p50_ms": float(np.median(ages)), "reading_age_p99_ms": float(np.percentile(ages, 99)),
           "models": args.model}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
