"""What the live view costs the control loop: the loop's tick work (``ControlLoop.tick``: read the
fingertips, the controller, the commands, the tick log and its listeners) with and without a
``RunView`` attached, on the lock-step rig with the shipped models, through a gentle grasp.

The view's own threads (the rows sent as columns, five image threads at ``--image-hz``) run beside
the loop as they do in ``farm run --view``; what they take from the loop's thread is in the
difference.

Run::

    .venv/bin/python benchmarks/bench_view.py [--ticks 600] [--image-hz 5]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from control_pc.control.adapters import GentleGraspStep
from control_pc.control.lockstep import LockstepFingertips, LockstepRig, sensor_configs
from control_pc.controllers import GentleGrasp, load_gains
from control_pc.experiments.recording import TickLog
from control_pc.experiments.rig import WorldExperimenter
from control_pc.experiments.runner import with_shipped_models
from microtac_farm import FINGERS
from microtac_farm.sim.world.api import WorldAPI
from microtac_farm.sim.world.params import WorldParams
from microtac_farm.sim.world.world import World

REPO = Path(__file__).resolve().parents[1]


def run(ticks: int, view_mode, image_hz: float, folder: Path) -> dict:
    api = WorldAPI(World(WorldParams()))
    live = sensor_configs(REPO / "configs" / "sensors" / "live")
    tips = LockstepFingertips(api, configs=with_shipped_models(live, "onnx"),
                              processing=live["index"].processing, latency_ticks=1)
    ticklog = TickLog(folder / "ticks.csv", WorldExperimenter(api))
    ticklog.set_context("bench", "gentle")
    view = None
    if view_mode:
        from control_pc.view.live import RunView

        view = RunView(folder, "bench", mode=view_mode, image_hz=image_hz)
        ticklog.listeners.append(view.tick)
        for f in FINGERS:
            view.add_images(f, lambda f=f: tips.image(f))
    gains = load_gains()
    rig = LockstepRig(api, tips, GentleGraspStep(GentleGrasp(gains.gentle)), on_tick=ticklog)
    tick = rig.loop.tick
    spent: list = []

    def timed(now_s=None):
        t0 = time.perf_counter()
        record = tick(now_s)
        spent.append((time.perf_counter() - t0) * 1e3)
        return record

    rig.loop.tick = timed
    rig.hand.set_position(7050)
    rig.run(ticks / rig.config.rate_hz)
    if view is not None:
        view.close()
    ticklog.close()
    ms = np.asarray(spent[30:])  # after the first half second (models warm)
    return {"view": view_mode or "none", "ticks": int(ms.size), "mean_ms": float(ms.mean()),
            "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=600)
    ap.add_argument("--image-hz", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=2, help="alternate without / with this many times")
    args = ap.parse_args()
    results = []
    for _ in range(args.repeats):
        for mode in (None, "rrd"):
            with tempfile.TemporaryDirectory() as tmp:
                results.append(run(args.ticks, mode, args.image_hz, Path(tmp)))
                print(json.dumps(results[-1]), flush=True)
    base = [r for r in results if r["view"] == "none"]
    view = [r for r in results if r["view"] != "none"]
    for key in ("mean_ms", "p50_ms", "p99_ms"):
        a, b = np.mean([r[key] for r in base]), np.mean([r[key] for r in view])
        print(f"tick work {key[:-3]}: {a:.3f} ms without the view, {b:.3f} ms with it ({b - a:+.3f} ms)")


if __name__ == "__main__":
    main()
