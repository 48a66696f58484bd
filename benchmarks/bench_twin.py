"""Cost of one simulated frame: solve the contact, render 1280x720, process to 240x135, on one core.

Run::

    .venv/bin/python benchmarks/bench_twin.py [--frames 500]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.processing import process_frame
from microtac_farm.sim.twin import ContactPose, TwinSensor, make_sensor_params
from microtac_farm.sim.twin.contact import solve_contact


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=500)
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    import cv2

    cv2.setNumThreads(1)
    twin = TwinSensor(make_sensor_params("index"))
    rng = np.random.default_rng(0)
    poses = [ContactPose(rng.uniform(0, 4), rng.uniform(-20, 20), rng.uniform(-20, 20),
                         rng.uniform(-2, 2), rng.uniform(-2, 2)) for _ in range(args.frames)]
    params = ProcessingConfig()
    stages = {"contact + markers": [], "render 1280x720": [], "process to 240x135": []}
    for pose in poses[:20]:
        process_frame(twin.observe(pose)[0], params)
    for pose in poses:
        t0 = time.perf_counter()
        contact = solve_contact(pose, twin.contact_params)
        points = twin.marker_positions(contact)
        t1 = time.perf_counter()
        frame = twin.render_markers(points)
        t2 = time.perf_counter()
        process_frame(frame, params)
        t3 = time.perf_counter()
        for key, dt in zip(stages, (t1 - t0, t2 - t1, t3 - t2)):
            stages[key].append(dt * 1e3)
    total = np.sum([np.asarray(v) for v in stages.values()], axis=0)
    print(f"one core, {args.frames} random poses; ms per frame")
    print(f"{'stage':<22} {'p50':>7} {'p99':>7} {'mean':>7}")
    for key, values in {**stages, "total": total}.items():
        v = np.asarray(values)
        print(f"{key:<22} {np.percentile(v, 50):7.3f} {np.percentile(v, 99):7.3f} {v.mean():7.3f}")


if __name__ == "__main__":
    main()
