"""One change at a time to the real-TacTip individual model, scored on an honest held-out split.

Each run trains one model on a sensor's training frames less the held-out ones (``--held-out``:
``late``, the last 20 % collected; ``blocked``, 20 % in stretches spread along the collection,
``microtac_farm.learning.datasets.blocked_split``; where the order follows a label, as
franka_tactip_1's follows z, ``--label-order-ok`` holds out bands of that label) and prints, as
one JSON line, its MAE per target on the held-out set, on the random validation set and on the
whole of ``val/`` (which no run trains on). ``--change`` is the one thing that differs from the
baseline (the shipped recipe: MSE, 3 px random shifts):

- ``l1``: the L1 loss (the MAE the models are judged by);
- ``gamma``: a random gamma on each draw (``--gamma`` of 0.4), against threshold and lighting drift;
- ``diffref``: the input is the frame minus the sensor's no-contact reference frame
  (``train/processed_images/image_0.png``; cr_tactip has one), 128 + difference / 2;
- ``diffmean``: the same against the mean training frame, rounded (for a sensor without one).

Run::

    .venv/bin/python benchmarks/bench_shear_changes.py --data ../shared/data/tactip_real \\
        --sensor cr_tactip --held-out late --change diffref [--size 64] [--epochs 15] [--seed 0] \
        [--save-predictions s0.npz]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from microtac_farm.common.recordings import load_frame
from microtac_farm.learning.datasets import blocked_split, collection_split, load_dataset
from microtac_farm.learning.training import TrainConfig, model_scores, train
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.model.cnn import CNNArchitecture, PoseForceCNN
from microtac_farm.node.processing import process_frame, reference_difference

CHANGES = ("base", "l1", "gamma", "diffref", "diffmean")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="folder with <sensor>/train and <sensor>/val")
    ap.add_argument("--sensor", required=True)
    ap.add_argument("--held-out", choices=["late", "blocked"], default="late")
    ap.add_argument("--change", choices=CHANGES, default="base")
    ap.add_argument("--label-order-ok", action="store_true",
                    help="split by the frames' order even where it follows a label (franka_tactip_1's"
                         " follows z: the held set is then bands of depth, an extrapolation test)")
    ap.add_argument("--size", type=int, default=64, help="square input, pixels")
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None, help="also append the JSON line to this file")
    ap.add_argument("--save-predictions", default=None,
                    help="write the held and random sets' predictions and targets (physical units) to"
                         " this .npz, to average several runs' outputs (an ensemble)")
    args = ap.parse_args()
    folder = Path(args.data) / args.sensor
    params = ProcessingConfig(size=(args.size, args.size), interpolation="area")
    d = {k: load_dataset(folder / k, "tactip_real", params) for k in ("train", "val")}
    if args.change.startswith("diff"):
        ref_path = folder / "train" / "processed_images" / "image_0.png"
        if args.change == "diffref" and not ref_path.exists():
            raise SystemExit(f"{ref_path}: no no-contact reference frame for --change diffref")
        ref = (process_frame(load_frame(ref_path), params) if args.change == "diffref"
               else np.rint(d["train"].images.astype(np.float32).mean(axis=0)).astype(np.uint8))
        for ds in d.values():
            ds.images = reference_difference(ds.images, ref)
    sp = (collection_split if args.held_out == "late" else blocked_split)(
        d["train"], d["val"], 0.2, label_order_ok=args.label_order_ok)
    cfg = TrainConfig(epochs=args.epochs, threads=args.threads, seed=args.seed,
                      loss="l1" if args.change == "l1" else "mse",
                      augment_gamma=0.4 if args.change == "gamma" else 0.0)
    torch.manual_seed(args.seed)
    net = PoseForceCNN(CNNArchitecture(input_shape=(args.size, args.size), n_outputs=5))
    t0 = time.perf_counter()
    r = train(net, sp.train, sp.late, cfg, progress=True, monitor={"random": sp.random})
    net.load_state_dict(r.best_state)
    held, rand = model_scores(net, sp.late), model_scores(net, sp.random)
    if args.save_predictions:
        np.savez(args.save_predictions, held=held.predictions, held_targets=held.targets,
                 random=rand.predictions, random_targets=rand.targets, keys=np.array(held.keys))
    line = {"sensor": args.sensor, "held_out": args.held_out, "change": args.change, "size": args.size,
            "epochs": args.epochs, "seed": args.seed, "best_epoch": r.best_epoch,
            "seconds": time.perf_counter() - t0, "split": sp.describe(),
            "train_images_per_s": float(np.mean([h["train_images_per_s"] for h in r.history])),
            "mae": {"held": held.mae, "random": rand.mae,
                    "val": model_scores(net, d["val"]).mae}}
    print(json.dumps(line), flush=True)
    if args.out:
        with open(args.out, "a") as fh:
            fh.write(json.dumps(line) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
