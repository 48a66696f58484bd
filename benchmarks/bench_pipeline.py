"""Per-stage cost of one frame on a sensor node: capture, process, SSIM, predict.

capture: decoding one 1280x720 colour PNG of a replay (the camera's own read is not measurable here);
process: grey + crop + bilinear resize to 240x135; SSIM against the reference; predict: the CNN on
one thread (the default architecture and the paper's 480-kernel preset, untrained weights).

Run::

    .venv/bin/python benchmarks/bench_pipeline.py [--frames 300]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _fixtures import camera_recording  # noqa: E402

from microtac_farm.common.recordings import load_frame, read_recording  # noqa: E402
from microtac_farm.node.config import ProcessingConfig  # noqa: E402
from microtac_farm.node.processing import SSIMReference, process_frame  # noqa: E402


def timed(fn, n: int) -> np.ndarray:
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        fn(i)
        out.append((time.perf_counter() - t0) * 1e3)
    return np.asarray(out)


def row(name: str, ms: np.ndarray) -> str:
    return f"{name:<40} {np.percentile(ms, 50):8.3f} {np.percentile(ms, 99):8.3f} {ms.mean():8.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    args = ap.parse_args()
    import torch

    from microtac_farm.node.model.cnn import DEFAULT, PAPER_480
    from microtac_farm.node.model.onnx_runtime import OnnxPredictor, export_onnx
    from microtac_farm.node.model.predictor import TorchPredictor
    from microtac_farm.node.model.weights import make_untrained_weights

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        rec = read_recording(camera_recording(Path(tmp) / "rec", 60))
        params = ProcessingConfig(bbox=(160, 0, 1120, 540))  # a 16:9 box, as a node would crop
        raw = [load_frame(p) for p in rec.images]
        processed = [process_frame(f, params) for f in raw]
        ref = SSIMReference(process_frame(load_frame(rec.reference_image), params))
        n = args.frames
        print(f"one frame, 1280x720 BGR in, {params.size[0]}x{params.size[1]} out; ms over {n} frames")
        print(f"{'stage':<40} {'p50':>8} {'p99':>8} {'mean':>8}")
        print(row("capture (PNG decode)", timed(lambda i: load_frame(rec.images[i % 60]), n)))
        print(row("process", timed(lambda i: process_frame(raw[i % 60], params), n)))
        print(row("ssim", timed(lambda i: ref.score(processed[i % 60]), n)))
        for name, arch in (("default", DEFAULT), ("paper_480", PAPER_480)):
            pred = TorchPredictor(make_untrained_weights(Path(tmp) / f"{name}.pt", architecture=arch))
            for i in range(20):
                pred.predict(processed[i % 60])
            label = f"predict {name} {'x'.join(map(str, arch.conv_filters))}"
            print(row(label + " torch", timed(lambda i, p=pred: p.predict(processed[i % 60]), n)))
            onnx_pred = OnnxPredictor(export_onnx(pred.weights_path), threads=1)
            for i in range(20):
                onnx_pred.predict(processed[i % 60])
            print(row(label + " onnx", timed(lambda i, p=onnx_pred: p.predict(processed[i % 60]), n)))


if __name__ == "__main__":
    main()
