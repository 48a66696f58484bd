"""Marker displacement as the real-TacTip model's input, on the late split, trained without it.

Marker displacement here is the dense optical flow (OpenCV's Farneback) of each processed frame
against the sensor's no-contact reference frame (``train/processed_images/image_0.png``), both
processed at ``--flow-size`` as ``farm train`` would process them, area-resized to the model's
input and scaled to its pixels: two channels, x and y, stored at 1/16 px per grey level around 128.
``--input`` is

- ``difference+flow``: the reference difference (``128 + (frame - reference) / 2``) and the two
  flow channels;
- ``flow``: the two flow channels alone.

Everything else is the shipped cr_tactip recipe, trained as ``farm train --late-fraction 0.2
--select-on random`` does (``microtac_farm.learning.training.train``: MSE, batch 16, shifts of up
to 6 px, 30 epochs at most, the best epoch on the random set); the first convolution reads the
channels. Prints one JSON line: MAE per target on the random and the late set.
``--mean-of a.npz b.npz`` prints the MAE of the mean of saved predictions instead (an ensemble).

Run::

    .venv/bin/python benchmarks/bench_marker_displacement.py --data ../shared/data/tactip_real \\
        --input difference+flow --seed 0 --save-predictions s0.npz     # and --seed 1 ... s1.npz
    .venv/bin/python benchmarks/bench_marker_displacement.py --mean-of s0.npz s1.npz
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset
from tqdm import tqdm

from microtac_farm.common.recordings import load_frame
from microtac_farm.learning.datasets import TactileDataset, collection_split, load_dataset
from microtac_farm.learning.torch_data import random_shift
from microtac_farm.learning.training import TrainConfig, model_scores, train
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.model.cnn import CNNArchitecture, PoseForceCNN
from microtac_farm.node.processing import process_frame, reference_difference

INPUTS = ("difference+flow", "flow")
FLOW_GREY_PER_PX = 16  # +-8 px of flow span the uint8 range; 99.9 % of cr_tactip's flow is within


def flow_channels(images: np.ndarray, reference: np.ndarray, size: int) -> np.ndarray:
    """(N, H, W) uint8 frames -> (N, 2, size, size) uint8 flow against ``reference``, in pixels of
    the ``size`` x ``size`` input, ``128 + FLOW_GREY_PER_PX * flow``."""
    out = np.empty((len(images), 2, size, size), np.uint8)
    scale = size / images.shape[-1]
    for i, img in enumerate(tqdm(images, desc="flow", unit="frame", leave=False)):
        flow = cv2.calcOpticalFlowFarneback(reference, img, None, 0.5, 3, 15, 3, 5, 1.2, 0)
        small = cv2.resize(flow, (size, size), interpolation=cv2.INTER_AREA) * scale
        out[i] = np.clip(np.rint(128 + FLOW_GREY_PER_PX * small), 0, 255).transpose(2, 0, 1)
    return out


class _Channels(Dataset):
    """(N, C, H, W) uint8 images -> float tensors in [0, 1], shifted by up to ``shift`` px."""

    def __init__(self, images, targets, shift: int, seed: int):
        self.images, self.targets = images, torch.from_numpy(targets)
        self.shift, self.rng = shift, np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, i: int):
        im = random_shift(self.images[i], self.shift, self.rng)
        return torch.from_numpy(np.ascontiguousarray(im, dtype=np.float32) / 255.0), self.targets[i]


@dataclasses.dataclass
class _ChannelDataset(TactileDataset):
    """A TactileDataset whose images are (N, C, H, W): training sees every channel."""

    def torch(self, augment_shift_px=0, seed=0, augment_noise_std=0.0, augment_gamma=0.0):
        return _Channels(self.images, self.scaled_targets(), augment_shift_px, seed)


class _ChannelNet(PoseForceCNN):
    def __init__(self, arch: CNNArchitecture, channels: int):
        super().__init__(arch)
        self.features.block1.conv = nn.Conv2d(channels, arch.conv_filters[0], arch.kernel_size)

    def forward(self, x):
        return self.head(self.features(x))


def _mean_of(paths: list[str]) -> dict:
    runs = [np.load(p) for p in paths]
    keys = [str(k) for k in runs[0]["keys"]]
    line = {"mean_of": paths, "mae": {}}
    for name in ("random", "late"):
        pred = np.mean([r[name] for r in runs], axis=0)
        line["mae"][name] = dict(zip(keys, np.abs(pred - runs[0][f"{name}_targets"]).mean(0).tolist()))
    return line


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="folder with <sensor>/train and <sensor>/val")
    ap.add_argument("--sensor", default="cr_tactip")
    ap.add_argument("--input", choices=INPUTS, default="difference+flow")
    ap.add_argument("--size", type=int, default=128, help="square model input, pixels")
    ap.add_argument("--flow-size", type=int, default=256, help="square frames the flow is found on")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--shift", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None, help="also append the JSON line to this file")
    ap.add_argument("--save-predictions", default=None, help="the two sets' predictions, to this .npz")
    ap.add_argument("--mean-of", nargs="+", default=None, metavar="NPZ",
                    help="score the mean of these saved predictions and train nothing")
    args = ap.parse_args()
    if args.mean_of:
        line = _mean_of(args.mean_of)
    else:
        if not args.data:
            ap.error("--data is needed to train")
        line = _run(args)
    print(json.dumps(line), flush=True)
    if args.out:
        with open(args.out, "a") as fh:
            fh.write(json.dumps(line) + "\n")
    return 0


def _run(args) -> dict:
    folder = Path(args.data) / args.sensor
    ref_path = folder / "train" / "processed_images" / "image_0.png"
    if not ref_path.is_file():
        raise SystemExit(f"{ref_path}: no no-contact reference frame, which the flow is found against")
    sets = {}
    for part in ("train", "val"):
        by_size = {}
        for size in (args.size, args.flow_size):
            # as farm train processes a size: area below 240 px, bilinear from there
            params = ProcessingConfig(size=(size, size), interpolation="area" if size < 240 else "bilinear")
            ds = load_dataset(folder / part, "tactip_real", params)
            by_size[size] = (ds, process_frame(load_frame(ref_path), params))
        ds, ref = by_size[args.size]
        chans = [flow_channels(by_size[args.flow_size][0].images, by_size[args.flow_size][1], args.size)]
        if args.input == "difference+flow":
            chans.insert(0, reference_difference(ds.images, ref)[:, None])
        fields = {f.name: getattr(ds, f.name) for f in dataclasses.fields(ds)}
        sets[part] = _ChannelDataset(**{**fields, "images": np.concatenate(chans, axis=1)})
    sp = collection_split(sets["train"], sets["val"], 0.2)
    cfg = TrainConfig(epochs=args.epochs, augment_shift_px=args.shift, seed=args.seed, threads=args.threads)
    torch.manual_seed(args.seed)
    arch = CNNArchitecture(input_shape=(args.size, args.size), n_outputs=len(sp.train.labels))
    net = _ChannelNet(arch, sets["train"].images.shape[1])
    t0 = time.perf_counter()
    r = train(net, sp.train, sp.random, cfg, progress=True, monitor={"late": sp.late})
    net.load_state_dict(r.best_state)
    scores = {name: model_scores(net, getattr(sp, name)) for name in ("random", "late")}
    if args.save_predictions:
        np.savez(args.save_predictions, keys=np.array(scores["late"].keys),
                 **{n: s.predictions for n, s in scores.items()},
                 **{f"{n}_targets": s.targets for n, s in scores.items()})
    mae = {n: s.mae for n, s in scores.items()}
    return {"sensor": args.sensor, "input": args.input, "size": args.size, "flow_size": args.flow_size,
            "seed": args.seed, "best_epoch": r.best_epoch, "seconds": time.perf_counter() - t0,
            "split": sp.describe(), "mae": mae,
            "train_images_per_s": float(np.mean([h["train_images_per_s"] for h in r.history]))}


if __name__ == "__main__":
    raise SystemExit(main())
