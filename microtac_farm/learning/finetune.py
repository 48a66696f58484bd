"""Fine-tune each sensor's shipped model on data from its working range, keeping what it knew.

The paper's standard transfer ends with each sensor's model fine-tuned on that sensor's data; this
continues it with a second set from the range the grasps use (``microtac_farm.sim.grasp_data``)
mixed with as many of the sensor's original tap-and-shear samples, so the model stays good over
the paper's whole range. The label scaling is the model's own (the microtac preset's fixed
ranges), so the result drops in where the old weights were.

    python -m microtac_farm.learning.finetune --weights weights --grasp datasets_grasp \\
        --base datasets --epochs 5 --out weights
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from microtac_farm import FINGERS
from microtac_farm.learning.datasets import concat, load_dataset, split
from microtac_farm.learning.evaluate import evaluate
from microtac_farm.learning.training import TrainConfig, train
from microtac_farm.node.model.cnn import build_network
from microtac_farm.node.model.onnx_runtime import export_onnx
from microtac_farm.node.model.predictor import TorchPredictor
from microtac_farm.node.model.weights import load_weights, save_weights


def finetune_sensor(weights: Path, grasp, base_train: Path, base_val: Path, out: Path,
                    cfg: TrainConfig, seed: int = 0) -> dict:
    """``grasp``: one folder of working-range data, or several (each split 85/15, then joined)."""
    meta, state = load_weights(weights)
    params = meta.processing()
    folders = [Path(grasp)] if isinstance(grasp, (str, Path)) else [Path(g) for g in grasp]
    if not folders:
        raise ValueError("finetune needs at least one folder of working-range data")
    parts = [split(load_dataset(g, "microtac", params, progress=True, collection_ranges=False), 0.85, seed)
             for g in folders]
    g_train, g_val = concat([p[0] for p in parts]), concat([p[1] for p in parts])
    b_train = load_dataset(base_train, "microtac", params, progress=True, collection_ranges=False)
    b_val = load_dataset(base_val, "microtac", params, progress=True, collection_ranges=False)
    rng = np.random.default_rng(seed)
    keep = rng.permutation(len(b_train))[: len(g_train)]
    train_ds = concat([g_train, b_train.subset(keep)])
    val_ds = concat([g_val, b_val])
    if train_ds.labels != tuple(meta.labels):
        raise ValueError(f"{weights}: the model's labels {meta.labels} differ from the data's"
                         f" {train_ds.labels}")
    model = build_network(meta.architecture)
    model.load_state_dict(state)

    def mae(path: Path) -> dict:
        pred = TorchPredictor(path)
        return {"grasp": evaluate(pred, g_val).mae, "base": evaluate(pred, b_val).mae}

    before = mae(weights)
    result = train(model, train_ds, val_ds, cfg, progress=True, label=f"finetune {meta.finger}")
    training = dict(meta.training or {})
    names = ", ".join(str(g) for g in folders)
    training["stages"] = list(training.get("stages", [])) + [f"grasp range ({names})"]
    training["finetune"] = {"config": cfg.to_dict(), "grasp_data": [str(g) for g in folders],
                            "grasp_samples": len(g_train),
                            "base_samples": len(keep), "seconds": result.seconds,
                            "best_epoch": result.best_epoch, "history": result.history}
    save_weights(out, result.best_state, dataclasses.replace(meta, training=training))
    if out.suffix == ".pt":
        export_onnx(out)  # the sibling model.onnx (+ .onnx.json) a node without torch runs
    return {"sensor": meta.finger, "seconds": result.seconds, "before": before, "after": mae(out)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=Path("weights"), help="folder with <finger>/model.pt")
    ap.add_argument("--grasp", type=Path, required=True, nargs="+",
                    help="working-range data, each folder holding <finger>/ in the lab layout")
    ap.add_argument("--base", type=Path, required=True, help="tap-and-shear datasets, <finger>/train and val")
    ap.add_argument("--out", type=Path, default=Path("weights"))
    ap.add_argument("--sensors", default=",".join(FINGERS))
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--augment-shift-px", type=int, default=TrainConfig.augment_shift_px,
                    help="random image shift in training (px; default %(default)s). A shift moves every"
                         " marker as a uniform shear would, so 0 keeps the sub-pixel shear of a light grasp")
    ap.add_argument("--augment-noise-std", type=float, default=TrainConfig.augment_noise_std,
                    help="fresh white noise on every training draw (grey levels at the model's input"
                         " size; default %(default)s), so the model learns to ignore the camera's noise")
    ap.add_argument("--consistency-weight", type=float, default=TrainConfig.consistency_weight,
                    help="weight of the outputs' squared difference on two fresh noise draws of each"
                         " image (default %(default)s: off)")
    ap.add_argument("--consistency-noise-std", type=float, default=TrainConfig.consistency_noise_std,
                    help="grey levels of those draws (default %(default)s)")
    args = ap.parse_args(argv)
    cfg = TrainConfig(epochs=args.epochs, lr=args.lr, threads=args.threads, early_stop_patience=3,
                      augment_shift_px=args.augment_shift_px, augment_noise_std=args.augment_noise_std,
                      consistency_weight=args.consistency_weight,
                      consistency_noise_std=args.consistency_noise_std)
    report = []
    t0 = time.perf_counter()
    for f in [s for s in args.sensors.split(",") if s]:
        r = finetune_sensor(args.weights / f / "model.pt", [g / f for g in args.grasp],
                            args.base / f / "train", args.base / f / "val", args.out / f / "model.pt", cfg)
        report.append(r)
        print(json.dumps(r, default=float))
    print(f"fine-tuned {len(report)} sensors in {(time.perf_counter() - t0) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
