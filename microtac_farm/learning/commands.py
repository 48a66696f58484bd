"""``farm train`` and ``farm eval``.

Examples::

    farm train --strategy transfer --data datasets --out weights --epochs 20
    farm train --strategy individual --data datasets --sensors index,ring --device cuda
    farm eval --weights weights/transfer/index/model.pt --data datasets/index/test
    farm export-onnx --weights weights/*/model.pt

``--data`` is a folder with ``<finger>/train`` and ``<finger>/val`` (as ``farm datasets`` writes);
``farm eval`` prints the MAE per target in physical units and writes the scatter plot and a JSON
under ``outputs/eval/<timestamp>/``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from pathlib import Path

from microtac_farm import FINGERS
from microtac_farm.common.errors import FarmError
from microtac_farm.common.runs import run_folder

log = logging.getLogger(__name__)


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(v) for v in text.split(",") if v)


def _fraction(text: str) -> float:
    import argparse
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and 0 <= value < 1):
        raise argparse.ArgumentTypeError(f"a fraction in [0, 1) is needed, got {text}")
    return value


def _mae_table(rows: dict[str, dict[str, float]], sizes: dict[str, int]) -> str:
    keys = list(next(iter(rows.values())))
    w = max(10, *(len(n) for n in rows))
    lines = [f"  {'set':<{w}} {'frames':>6} " + " ".join(f"{k:>11}" for k in keys)]
    for name, mae in rows.items():
        lines.append(f"  {name:<{w}} {sizes[name]:>6} " + " ".join(f"{mae[k]:>11.4f}" for k in keys))
    return "\n".join(lines)


def _image_params(size: str):
    from microtac_farm.node.config import ProcessingConfig

    w, h = _ints(size)
    return ProcessingConfig(size=(w, h), interpolation="area" if w < 240 else "bilinear")


def _add_training_args(p, epochs: int) -> None:
    """The network and the schedule, the same for `farm train` and `farm compare`."""
    p.add_argument("--epochs", type=int, default=epochs,
                   help="most epochs per stage (early stopping may end sooner)")
    p.add_argument("--finetune-epochs", type=int, default=None,
                   help="transfer: epochs per sensor (None: --epochs)")
    p.add_argument("--filters", type=_ints, default=(32, 32, 32, 32), help="conv filters per layer")
    p.add_argument("--dense", type=_ints, default=(512, 512), help="units of the dense layers")
    p.add_argument("--kernel", type=int, default=3, help="convolution kernel size, pixels (odd)")
    p.add_argument("--dropout", type=float, default=0.0,
                   help="dropout after each dense layer while training (0: the paper's)")
    p.add_argument("--size", default="240,135", help="network input width,height")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam's learning rate")
    p.add_argument("--shift", type=int, default=3, help="random-shift augmentation, pixels")
    p.add_argument("--seed", type=int, default=0,
                   help="seeds the weights, the shuffling and the augmentation")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (None: torch's choice)")


def register(subparsers) -> None:
    from microtac_farm.helpformat import HelpFormatter as fmt
    t = subparsers.add_parser("train", help="train pose/force models by one of the paper's strategies",
                              formatter_class=fmt, epilog=TRAIN_EXAMPLES,
                              description="Train by one of the paper's strategies; the bar counts batches"
                                          " (with the stage's ETA). Ctrl-C saves the best finished epoch"
                                          " of the stage under way.")
    t.add_argument("--strategy", required=True, choices=["individual", "aggregate", "progressive",
                                                         "transfer"], help="the paper's four strategies")
    t.add_argument("--data", required=True, help="folder with <finger>/train and <finger>/val")
    t.add_argument("--sensors", default=",".join(FINGERS), help="comma-separated sensor folders")
    t.add_argument("--preset", default="microtac", help="microtac or tactip_real")
    t.add_argument("--out", default="weights", help="writes <out>/<strategy>/<sensor>/model.pt")
    _add_training_args(t, epochs=30)
    t.add_argument("--pretrained", default=None, help="transfer: start from this model.pt")
    t.add_argument("--preset-ranges", action="store_true",
                   help="scale labels by the preset's ranges, not each dataset's (for sensors "
                        "collected over different ranges, e.g. the two real TacTips)")
    t.add_argument("--late-fraction", type=_fraction, default=0.2,
                   help="hold out this last fraction of the training frames in collection order as "
                        "the 'late' validation set, which stands in for another collection run; "
                        "refused where that order follows a label (0: train on all of train/, "
                        "validate on val/ alone)")
    t.add_argument("--select-on", choices=["late", "random"], default="late",
                   help="the validation set that picks the best epoch and stops training")
    t.add_argument("--held-out", choices=["late", "blocked"], default="late",
                   help="what the 'late' set holds: the last --late-fraction collected, or (blocked) "
                        "that fraction in stretches spread along the collection (every fifth of ten "
                        "blocks at 0.2), for a sensor that drifts along its collection")
    t.add_argument("--loss", choices=["mse", "l1", "huber"], default="mse",
                   help="training loss on the label-scaled targets (mse: the paper's)")
    t.add_argument("--gamma", type=float, default=0.0,
                   help="augmentation against threshold and lighting drift: a random gamma on each "
                        "draw, log-uniform in [exp(-g), exp(g)] (0: off)")
    t.add_argument("--limit", type=int, default=None,
                   help="read only the first N frames of each set in collection order (a reduced run)")
    t.add_argument("--input", choices=["frame", "reference-difference"], default="frame",
                   help="what the network reads: the processed frame, or its difference from the "
                        "sensor's no-contact reference frame (128 + (frame - reference) / 2), which "
                        "the node then takes from capture_reference() or its config's reference:")
    t.add_argument("--reference", default=None,
                   help="--input reference-difference: the no-contact reference image (default: "
                        "<data>/<sensor>/train/processed_images/image_0.png, the lab layout's)")
    t.add_argument("--no-channels-last", dest="channels_last", action="store_false",
                   help="train in the standard NCHW memory layout (channels-last is faster on a CPU)")
    t.set_defaults(func=run_train)

    e = subparsers.add_parser("eval", help="MAE per target and scatter plots of a model on data",
                              formatter_class=fmt, epilog=EVAL_EXAMPLES)
    e.add_argument("--weights", required=True, help="a model.pt")
    e.add_argument("--data", required=True, help="a labelled lab-layout folder")
    e.add_argument("--preset", default=None, help="label preset (None: from the weights)")
    e.add_argument("--out", default="outputs", help="writes <out>/eval/<timestamp>/")
    e.add_argument("--reference", default=None,
                   help="a model that reads the reference difference: the no-contact reference image"
                        " (default: the sensor folder's train/processed_images/image_0.png, or"
                        " --data's own processed_images/image_0.png)")
    e.add_argument("--late-fraction", type=_fraction, default=0.2,
                   help="also score the late and random validation sets `farm train` holds out "
                        "(when --data has train/ and val/), or the last fraction of --data's frames "
                        "in collection order beside the rest; 0: --data's frames only")
    e.set_defaults(func=run_eval)

    c = subparsers.add_parser("compare", help="the paper's comparison of the four strategies",
                              formatter_class=fmt, epilog=COMPARE_EXAMPLES)
    c.add_argument("--data", required=True, help="folder with <finger>/train, val and test")
    c.add_argument("--sensors", default=",".join(FINGERS), help="comma-separated sensor folders")
    c.add_argument("--strategies", default="individual,aggregate,progressive,transfer",
                   help="comma-separated strategies to compare")
    c.add_argument("--preset", default="microtac", help="microtac or tactip_real")
    _add_training_args(c, epochs=12)
    c.add_argument("--out", default="outputs", help="writes <out>/compare/<timestamp>/")
    c.add_argument("--docs", default=None, help="also copy the tables and figures here")
    c.add_argument("--limit", type=int, default=None,
                   help="use the first N frames of each set (a reduced run)")
    c.add_argument("--save-weights", default=None,
                   help="write the standard-transfer models as <dir>/<sensor>/model.pt (+ .onnx)")
    c.set_defaults(func=run_compare)

    n = subparsers.add_parser("ensemble", help="one model of several trained apart (their mean)",
                              formatter_class=fmt, epilog=ENSEMBLE_EXAMPLES,
                              description="Write one weights file (and its ONNX export) whose output "
                                          "is the mean of the members'; they must read the same input "
                                          "the same way and predict the same labels.")
    n.add_argument("--members", nargs="+", required=True, help="two or more model.pt files")
    n.add_argument("--out", required=True, help="the ensemble's model.pt")
    n.set_defaults(func=run_ensemble)

    x = subparsers.add_parser("export-onnx", help="write <weights>.onnx for the ONNX Runtime option",
                              formatter_class=fmt,
                              epilog="example:\n  farm export-onnx --weights weights/*/model.pt")
    x.add_argument("--weights", required=True, nargs="+", help="model.pt file(s)")
    x.set_defaults(func=run_export)


TRAIN_EXAMPLES = """examples:
  farm train --strategy transfer --data datasets --out weights --epochs 20
  farm train --strategy individual --data datasets --sensors index --limit 200 --epochs 2   # a quick check"""
EVAL_EXAMPLES = """example:
  farm eval --weights weights/index/model.pt --data datasets/index/test"""
ENSEMBLE_EXAMPLES = """example:
  farm train --strategy individual ... --seed 0 --out /tmp/s0; farm train ... --seed 1 --out /tmp/s1
  farm ensemble --members /tmp/s0/individual/cr_tactip/model.pt /tmp/s1/individual/cr_tactip/model.pt \\
      --out weights/tactip_real/cr_tactip/model.pt"""
COMPARE_EXAMPLES = """examples:
  farm compare --data datasets --epochs 12
  farm compare --data datasets --sensors index,ring --limit 300 --epochs 2   # a reduced run"""


def run_compare(args) -> int:
    import shutil

    from microtac_farm.learning.compare import compare, format_tables, per_sensor_table
    from microtac_farm.learning.evaluate import plot_scatter
    from microtac_farm.learning.training import TrainConfig
    from microtac_farm.node.model.cnn import CNNArchitecture

    sensors = [s for s in args.sensors.split(",") if s]
    strategies = tuple(s for s in args.strategies.split(",") if s)
    params = _image_params(args.size)
    folder = run_folder(args.out, "compare")
    handler = logging.FileHandler(folder / "log.txt")
    logging.getLogger().addHandler(handler)
    cfg = TrainConfig(epochs=args.epochs, lr=args.lr, augment_shift_px=args.shift, seed=args.seed,
                      device=args.device, threads=args.threads)
    finetune = dataclasses.replace(cfg, epochs=args.finetune_epochs) if args.finetune_epochs else None
    n_outputs = 6 if args.preset == "microtac" else 5
    try:
        arch = CNNArchitecture(conv_filters=args.filters, dense_units=args.dense, dropout=args.dropout,
                               kernel_size=args.kernel,
                               input_shape=(params.size[1], params.size[0]), n_outputs=n_outputs)
    except ValueError as exc:
        raise FarmError(f"the network: {exc}") from exc
    (folder / "config.json").write_text(json.dumps({**vars(args), "func": None,
                                                    "architecture": arch.to_dict()}, indent=2, default=str))

    def note(line: str) -> None:
        print(line, flush=True)
        log.info("%s", line)

    t0 = time.perf_counter()
    result = compare(Path(args.data), sensors, arch, cfg, strategies, args.preset, params, finetune,
                     progress=True, log=note, limit=args.limit)
    tables = format_tables(result)
    per_sensor = per_sensor_table(result)
    (folder / "tables.md").write_text(tables + "\n\nPer sensor (test sets):\n\n" + per_sensor + "\n")
    summary = {
        "sensors": sensors, "wall_s": time.perf_counter() - t0, "config": result.config,
        "mean_mae": {s: r.mean_mae for s, r in result.results.items()},
        "per_sensor_mae": {s: {k: v.mae for k, v in r.scores.items()} for s, r in result.results.items()},
        "strategy_wall_s": {s: r.seconds for s, r in result.results.items()},
        "model_seconds": {s: {k: m.seconds for k, m in r.models.items()} for s, r in result.results.items()},
    }
    if "individual" in result.results:
        summary["improvement_over_individual_pct"] = result.improvement_over_individual()
    (folder / "summary.json").write_text(json.dumps(summary, indent=2))
    for s in ("individual", "transfer"):
        if s in result.results:
            for sensor, sc in result.results[s].scores.items():
                plot_scatter(sc, folder / f"scatter_{s}_{sensor}.png", title=f"{s} model, {sensor} test set")
    print(tables)
    print(f"wrote {folder}/ (config.json, log.txt, tables.md, summary.json, scatter_*.png)")
    if args.docs:
        docs = Path(args.docs)
        docs.mkdir(parents=True, exist_ok=True)
        for name in ["tables.md", "summary.json"] + [p.name for p in folder.glob("scatter_*.png")]:
            shutil.copy(folder / name, docs / name)
    if args.save_weights and "transfer" in result.results:
        from microtac_farm.node.model.onnx_runtime import export_onnx
        from microtac_farm.node.model.weights import WeightsMetadata, save_weights

        labels = next(iter(result.results["transfer"].scores.values())).labels
        for sensor, m in result.results["transfer"].models.items():
            meta = WeightsMetadata(architecture=arch, image=params, labels=labels,
                                   finger=sensor if sensor in FINGERS else None, sensor=sensor,
                                   training={"strategy": "transfer", "seconds": m.seconds,
                                             "config": result.config, "stages": m.stages,
                                             "test_mae": result.results["transfer"].scores[sensor].mae})
            path = save_weights(Path(args.save_weights) / sensor / "model.pt", m.state, meta)
            export_onnx(path)
            print(f"saved {path} (+ .onnx)")
    logging.getLogger().removeHandler(handler)
    handler.close()
    return 0


def run_ensemble(args) -> int:
    from microtac_farm.node.model.onnx_runtime import export_onnx
    from microtac_farm.node.model.weights import ensemble_weights

    path = ensemble_weights(args.members, args.out)
    export_onnx(path)
    print(f"{path} (+ .onnx): the mean of {len(args.members)} models")
    return 0


def run_export(args) -> int:
    import numpy as np

    from microtac_farm.node.model.onnx_runtime import OnnxPredictor, export_onnx
    from microtac_farm.node.model.predictor import TorchPredictor

    for weights in args.weights:
        out = export_onnx(weights)
        torch_pred, onnx_pred = TorchPredictor(weights), OnnxPredictor(out)
        h, w = torch_pred.input_shape
        rng = np.random.default_rng(0)
        images = rng.integers(0, 256, (16, h, w), dtype=np.uint8)
        if torch_pred.needs_reference:  # any frame will do as the reference for the comparison
            reference = rng.integers(0, 256, (h, w), dtype=np.uint8)
            torch_pred.set_reference(reference)
            onnx_pred.set_reference(reference)
        diff = float(np.abs(torch_pred.predict_batch(images) - onnx_pred.predict_batch(images)).max())
        if diff > 1e-4:
            raise FarmError(f"{out}: ONNX predictions differ from PyTorch's by {diff:.2e} (> 1e-4)")
        print(f"{out} (max difference from PyTorch over 16 frames: {diff:.1e})")
    return 0


def _lab_reference(folder: Path) -> Path:
    """Where the lab layout keeps a sensor's no-contact frame."""
    return folder / "train" / "processed_images" / "image_0.png"


def _reference_image(ref: Path, params):
    """The no-contact reference frame ``ref`` through the model's processing."""
    from microtac_farm.common.errors import FrameError
    from microtac_farm.common.recordings import load_frame
    from microtac_farm.node.processing import process_frame

    if not ref.is_file():
        raise FarmError(f"{ref}: no such reference frame; --input reference-difference needs the "
                        f"sensor's no-contact frame (--reference PATH)")
    try:
        return process_frame(load_frame(ref), params)
    except (FrameError, ValueError) as exc:
        raise FarmError(f"reference frame {ref}: {exc}") from exc


def run_train(args) -> int:
    from microtac_farm.learning.datasets import blocked_split, collection_split, load_dataset
    from microtac_farm.learning.strategies import run_strategy
    from microtac_farm.learning.training import TrainConfig, TrainingInterrupted, model_scores
    from microtac_farm.node.model.cnn import CNNArchitecture
    from microtac_farm.node.model.onnx_runtime import export_onnx
    from microtac_farm.node.model.weights import WeightsMetadata, load_weights, save_weights
    from microtac_farm.node.processing import reference_difference

    root = Path(args.data)
    sensors = [s for s in args.sensors.split(",") if s]
    params = _image_params(args.size)
    if args.reference and len(sensors) > 1:
        raise FarmError(f"--reference names one sensor's no-contact frame, and --sensors names "
                        f"{len(sensors)}; leave it out to use each sensor's "
                        "train/processed_images/image_0.png")
    data, monitor, splits, references = {}, {}, {}, {}
    for s in sensors:
        folder = root / s
        if not (folder / "train").is_dir() or not (folder / "val").is_dir():
            raise FarmError(f"{folder} needs train/ and val/ folders (run `farm datasets --out {root}`)")
        own = not args.preset_ranges
        if args.limit is not None and args.limit < 2:
            raise FarmError(f"--limit must be at least 2 frames, got {args.limit}")
        train_ds = load_dataset(folder / "train", args.preset, params, limit=args.limit, progress=True,
                                collection_ranges=own)
        val_ds = load_dataset(folder / "val", args.preset, params, limit=args.limit, progress=True,
                              collection_ranges=own)
        if args.input == "reference-difference":
            ref_path = Path(args.reference) if args.reference else _lab_reference(folder)
            reference = _reference_image(ref_path, params)
            for ds in (train_ds, val_ds):
                ds.images = reference_difference(ds.images, reference)
            references[s] = str(ref_path)
        if args.late_fraction > 0:
            try:
                sp = (blocked_split if args.held_out == "blocked" else collection_split)(
                    train_ds, val_ds, args.late_fraction)
            except ValueError as exc:
                raise FarmError(f"--late-fraction {args.late_fraction}: {exc}") from exc
            splits[s] = sp
            chosen, other = ("late", "random") if args.select_on == "late" else ("random", "late")
            data[s] = (sp.train, getattr(sp, chosen))
            monitor[s] = {other: getattr(sp, other)}
            where = "collected from" if args.held_out == "late" else "in stretches from"
            print(f"{s}: {len(sp.train)} training frames; validation: random {len(sp.random)}, late "
                  f"{len(sp.late)} ({args.held_out}, {where} {sp.cut:g} on); the best epoch is chosen on"
                  f" {chosen}")
        else:
            data[s] = (train_ds, val_ds)
    labels = data[sensors[0]][0].labels
    try:
        arch = CNNArchitecture(conv_filters=args.filters, dense_units=args.dense, dropout=args.dropout,
                               kernel_size=args.kernel,
                               input_shape=(params.size[1], params.size[0]), n_outputs=len(labels))
        cfg = TrainConfig(epochs=args.epochs, lr=args.lr, augment_shift_px=args.shift, seed=args.seed,
                          device=args.device, threads=args.threads, channels_last=args.channels_last,
                          loss=args.loss, augment_gamma=args.gamma)
    except ValueError as exc:
        raise FarmError(str(exc)) from exc
    finetune = None
    if args.finetune_epochs:
        finetune = dataclasses.replace(cfg, epochs=args.finetune_epochs)
    pretrained = load_weights(args.pretrained)[1] if args.pretrained else None
    t0 = time.perf_counter()
    try:
        models = run_strategy(args.strategy, data, arch, cfg, progress=True, pretrained=pretrained,
                              finetune_cfg=finetune, monitor=monitor)
    except TrainingInterrupted as stop:
        return _save_interrupted(args, stop, arch, params, labels, cfg, root, sensors)
    for s, m in models.items():
        finger = s if s in FINGERS and m.finger is not None else None
        training = {"strategy": args.strategy, "stages": m.stages, "seconds": m.seconds,
                    "config": cfg.to_dict(), "data": str(root), "history": m.history}
        rates = [h["train_images_per_s"] for h in m.history if "train_images_per_s" in h]
        if s in splits:
            from microtac_farm.node.model.cnn import PoseForceCNN

            net = PoseForceCNN(arch)
            net.load_state_dict(m.state)
            sp = splits[s]
            maes = {"random": model_scores(net, sp.random, args.device).mae,
                    "late": model_scores(net, sp.late, args.device).mae}
            training["validation"] = {"split": sp.describe(), "late_fraction": args.late_fraction,
                                      "held_out": args.held_out,
                                      "selected_on": args.select_on, "mae": maes}
            held = (f"the last {args.late_fraction:.0%} collected" if args.held_out == "late" else
                    f"{args.late_fraction:.0%} in stretches along the collection")
            print(f"{s}: MAE per target on the two validation sets (late: {held}, as another run)")
            print(_mae_table(maes, {"random": len(sp.random), "late": len(sp.late)}))
        if s in references:
            training["reference"] = references[s]
        meta = WeightsMetadata(architecture=arch, image=params, labels=labels, finger=finger,
                               sensor=s, training=training, input=args.input.replace("-", "_"))
        path = save_weights(Path(args.out) / args.strategy / s / "model.pt", m.state, meta)
        export_onnx(path)  # what a node without torch runs
        best = min((h["val_loss"] for h in m.history), default=float("nan"))
        rate = f", {sum(rates) / len(rates):.0f} images/s" if rates else ""
        print(f"{s}: {path} (+ .onnx; best validation loss {best:.5f}, {m.seconds / 60:.1f} min{rate})")
    print(f"strategy {args.strategy}: {time.perf_counter() - t0:.0f} s in all")
    return 0


def _save_interrupted(args, stop, arch, params, labels, cfg, root: Path, sensors: list) -> int:
    """Ctrl-C in a stage: its best finished epoch is saved where that stage's model goes (the
    sensor's folder for a one-sensor stage, ``<strategy>/<stage>/`` for a shared one), marked
    interrupted in its metadata."""
    from microtac_farm.node.model.weights import WeightsMetadata, save_weights

    r, stage = stop.result, stop.label.split()[-1]
    if r.best_epoch < 0:
        print(f"\ninterrupted in {stop.label} before its first epoch finished: nothing saved")
        return 130
    finger = stage if stage in FINGERS else None
    meta = WeightsMetadata(architecture=arch, image=params, labels=labels, finger=finger, sensor=stage,
                           input=args.input.replace("-", "_"),
                           training={"strategy": args.strategy, "stages": [stop.label], "interrupted": True,
                                     "best_epoch": r.best_epoch, "seconds": r.seconds,
                                     "config": cfg.to_dict(), "data": str(root), "history": r.history})
    path = save_weights(Path(args.out) / args.strategy / stage / "model.pt", r.best_state, meta)
    print(f"\ninterrupted in {stop.label}: saved its best epoch ({r.best_epoch + 1} of"
          f" {len(r.history)} finished, validation loss {r.best_val_loss:.5f}) to {path}")
    return 130


def run_eval(args) -> int:
    import numpy as np

    from microtac_farm import resources
    from microtac_farm.learning.datasets import (
        OrderFollowsLabel,
        collection_order,
        collection_split,
        load_dataset,
    )
    from microtac_farm.learning.evaluate import evaluate, mae_by_band, plot_by_band, plot_scatter
    from microtac_farm.node.model.predictor import TorchPredictor

    weights = resources.user_path(args.weights)  # weights/index/model.pt: the shipped one
    if not Path(weights).is_file():
        raise FarmError(f"--weights {args.weights}: no such file (a model.pt that `farm train` wrote)")
    if not Path(args.data).is_dir():
        raise FarmError(f"--data {args.data}: no such folder (a labelled lab-layout folder)")
    pred = TorchPredictor(weights)
    if pred.needs_reference:  # the sensor's own no-contact frame, where the lab layout keeps it
        data_dir = Path(args.data)
        candidates = [_lab_reference(data_dir), data_dir / "processed_images" / "image_0.png",
                      _lab_reference(data_dir.parent)]
        found = [p for p in candidates if p.is_file()]
        reference = Path(args.reference) if args.reference else (found or candidates)[0]
        pred.set_reference(_reference_image(reference, pred.metadata.processing()))
    preset = args.preset or ("microtac" if pred.output_keys[-1] == "fz_n" else "tactip_real")
    data = Path(args.data)
    sets: dict = {}
    no_late = None  # why there are no sets by collection order, when the order follows a label
    if (data / "train").is_dir() and (data / "val").is_dir():  # a sensor folder: farm train's split
        train_ds = load_dataset(data / "train", preset, pred.metadata.processing(), progress=True)
        ds = load_dataset(data / "val", preset, pred.metadata.processing(), progress=True)
        sets["val"] = ds
        if args.late_fraction > 0:
            try:
                sp = collection_split(train_ds, ds, args.late_fraction)
            except OrderFollowsLabel as exc:
                no_late, sp = str(exc), None
            except ValueError as exc:
                raise FarmError(f"--late-fraction {args.late_fraction}: {exc}") from exc
            if sp is not None:
                sets["random"], sets["late"] = sp.random, sp.late
            if sp is not None and sp.one_numbering:  # its validation frames: unseen by a model on all
                random_names = set(sp.random.names)
                sets["late_val"] = ds.subset([i for i, n in enumerate(ds.names) if n not in random_names])
    else:
        ds = load_dataset(data, preset, pred.metadata.processing(), progress=True)
        sets["all"] = ds
        if args.late_fraction > 0 and ds.collected is not None and len(ds) >= 2:
            try:
                order = collection_order(ds, "evaluated")
            except OrderFollowsLabel as exc:
                no_late = str(exc)
            else:
                rank = np.argsort(order, kind="stable")
                n_late = max(1, int(round(args.late_fraction * len(ds))))
                sets["early"], sets["late"] = ds.subset(rank[:-n_late]), ds.subset(rank[-n_late:])
    scores = evaluate(pred, ds)
    maes = {name: (scores if part is ds else evaluate(pred, part)).mae for name, part in sets.items()}
    # the errors by contact depth: shear in particular is far harder in shallow contact
    by_depth = mae_by_band(scores, "z_mm", 5) if "z_mm" in scores.keys and len(ds) >= 10 else []
    folder = run_folder(args.out, "eval")
    png = plot_scatter(scores, folder / "scatter.png", title=f"{args.weights} on {ds.root}")
    if by_depth:
        plot_by_band(by_depth, scores.labels, folder / "by_depth.png", title=f"MAE by depth: {ds.root}")
    (folder / "summary.json").write_text(json.dumps({
        "weights": args.weights, "data": args.data, "n": len(ds), "mae": scores.mae,
        "late_fraction": args.late_fraction,
        "sets": {k: {"n": len(v), "mae": maes[k]} for k, v in sets.items()},
        **({"no_late_sets": no_late} if no_late else {}),
        **({"by_depth": by_depth} if by_depth else {}),
    }, indent=2))
    print(f"{len(ds)} frames of {ds.root}; MAE per target:")
    for key, value in scores.mae.items():
        print(f"  {key:<12} {value:.4f}")
    if len(sets) > 1:
        print(f"by collection order (late: the last {args.late_fraction:.0%} collected):")
        print(_mae_table(maes, {k: len(v) for k, v in sets.items()}))
    if no_late:
        print(f"no sets by collection order: {no_late}")
    if by_depth:
        names = [f"{i + 1}: {b['low']:.2f}-{b['high']:.2f}" for i, b in enumerate(by_depth)]
        print(f"by depth (z_mm of {ds.root}'s frames in five equal-count bands, shallowest first):")
        print(_mae_table({n: b["mae"] for n, b in zip(names, by_depth)},
                         {n: b["n"] for n, b in zip(names, by_depth)}))
    figures = f"{png}, {folder / 'by_depth.png'}" if by_depth else f"{png}"
    print(f"wrote {figures} and {folder / 'summary.json'}")
    return 0
