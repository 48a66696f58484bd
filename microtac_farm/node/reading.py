"""One frame to one reading: process -> SSIM -> predict, the pipeline every reading goes through.

A sensor node (``VirtualSensor``) and the lock-step fingertips (``control_pc.control.lockstep``)
both call ``read_frame``, so a lock-step run reads what a node would compute from the same frame.

Example::

    out = read_frame("index", image, ProcessingConfig(), SSIMReference(reference), predictor)
    out.ssim, out.predictions["fz_n"], out.stage_s["predict"]
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from microtac_farm.common.errors import FrameError
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.processing import SSIMReference, process_frame


@dataclass(frozen=True)
class FrameReading:
    """What one frame gives: the processed image, its SSIM (None without a reference) and the
    model's predictions as plain floats (None without a model), with each stage's duration."""

    processed: np.ndarray
    ssim: Optional[float]
    predictions: Optional[dict]
    stage_s: dict  # process, ssim, predict, total (seconds)


def process(finger: str, image: np.ndarray, processing: ProcessingConfig) -> np.ndarray:
    """Grey, crop, threshold/mask if configured, resize; ``FrameError`` naming the finger."""
    try:
        return process_frame(image, processing)
    except ValueError as exc:
        raise FrameError(f"sensor '{finger}': cannot process a {image.shape} frame: {exc}") from exc


def read_frame(finger: str, image: np.ndarray, processing: ProcessingConfig,
               reference: Optional[SSIMReference], predictor) -> FrameReading:
    """Process ``image``, score it against ``reference`` and predict with ``predictor`` (either may
    be None; a predictor that reads the reference difference predicts nothing until it has one)."""
    t0 = time.perf_counter()
    processed = process(finger, image, processing)
    t1 = time.perf_counter()
    ssim = None if reference is None else float(reference.score(processed))
    t2 = time.perf_counter()
    predictions = None
    if predictor is not None and predictor.ready:
        predictions = {k: float(v) for k, v in predictor.predict(processed).items()}
    t3 = time.perf_counter()
    return FrameReading(processed, ssim, predictions,
                        {"process": t1 - t0, "ssim": t2 - t1, "predict": t3 - t2, "total": t3 - t0})


__all__ = ["FrameReading", "process", "read_frame"]
