"""Per-frame inference time of the shipped fingertip models on one core, PyTorch against ONNX
Runtime, and the largest difference between their predictions.

Run::

    .venv/bin/python benchmarks/bench_shipped_models.py [--frames 300]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from microtac_farm import FINGERS
from microtac_farm.node.model.onnx_runtime import OnnxPredictor, onnx_for
from microtac_farm.node.model.predictor import TorchPredictor

REPO = Path(__file__).resolve().parents[1]


def per_frame_ms(predict, images) -> dict:
    for im in images[:20]:
        predict(im)
    times = []
    for im in images:
        t0 = time.perf_counter()
        predict(im)
        times.append((time.perf_counter() - t0) * 1e3)
    return {"p50_ms": float(np.percentile(times, 50)), "p99_ms": float(np.percentile(times, 99))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = {}
    for f in FINGERS:
        weights = REPO / "weights" / f / "model.pt"
        tp = TorchPredictor(weights, threads=1)
        op = OnnxPredictor(onnx_for(weights), threads=1)
        h, w = tp.input_shape
        images = np.random.default_rng(0).integers(0, 256, (args.frames, h, w), dtype=np.uint8)
        diff = float(np.abs(tp.predict_batch(images[:64]) - op.predict_batch(images[:64])).max())
        out[f] = {"input": [w, h], "torch": per_frame_ms(tp.predict, images),
                  "onnx": per_frame_ms(op.predict, images), "max_abs_difference": diff,
                  "weights_mb": weights.stat().st_size / 1e6}
        print(f, json.dumps(out[f]))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
