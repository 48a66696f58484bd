"""Size and single-frame CPU latency of the pose/force CNN (default and PAPER_480 architectures).

For each: parameter count, weights file size, and ``TorchPredictor.predict`` time per frame
(uint8 135x240 in, dict of physical values out; batch 1, 1 thread, p50/p99 over 200 frames after
20 warm-up frames).

Run::

    .venv/bin/python benchmarks/bench_model.py [--frames 200] [--warmup 20] [--threads 1]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from microtac_farm.node.model.cnn import DEFAULT, PAPER_480, CNNArchitecture, parameter_count
from microtac_farm.node.model.predictor import TorchPredictor
from microtac_farm.node.model.weights import make_untrained_weights


def bench(name: str, arch: CNNArchitecture, folder: Path, frames: int, warmup: int,
          threads: int) -> dict:
    path = make_untrained_weights(folder / f"{name}.pt", architecture=arch)
    pred = TorchPredictor(path, threads=threads)
    images = np.random.default_rng(0).integers(0, 256, (8, *arch.input_shape), dtype=np.uint8)
    for i in range(warmup):
        pred.predict(images[i % len(images)])
    times = np.empty(frames)
    for i in range(frames):
        t0 = time.perf_counter()
        pred.predict(images[i % len(images)])
        times[i] = time.perf_counter() - t0
    return {
        "name": name,
        "filters": "x".join(map(str, arch.conv_filters)),
        "params": parameter_count(arch),
        "file_mb": path.stat().st_size / 1e6,
        "p50_ms": 1e3 * float(np.percentile(times, 50)),
        "p99_ms": 1e3 * float(np.percentile(times, 99)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    print(f"torch {torch.__version__}, {platform.processor() or platform.machine()}, "
          f"{args.threads} thread(s), batch 1, input 135x240 uint8, "
          f"{args.frames} frames after {args.warmup} warm-up")
    header = (f"{'model':<10} {'filters':<16} {'params':>10} {'file MB':>8} "
              f"{'p50 ms':>8} {'p99 ms':>8}")
    print(header)
    print("-" * len(header))
    with tempfile.TemporaryDirectory() as tmp:
        for name, arch in (("default", DEFAULT), ("paper_480", PAPER_480)):
            r = bench(name, arch, Path(tmp), args.frames, args.warmup, args.threads)
            print(f"{r['name']:<10} {r['filters']:<16} {r['params']:>10,} {r['file_mb']:>8.2f} "
                  f"{r['p50_ms']:>8.2f} {r['p99_ms']:>8.2f}")


if __name__ == "__main__":
    main()
