"""CLI subcommands of this package (registered into `farm` by control_pc.cli).

Examples::

    farm collect --sensor index --n 3000 --out data/index                  # resumable
    farm collect --sensor index --n 3000 --out data/index --split-seed 0   # + train/ and val/
    farm datasets --out data/farm --workers 2                              # 5 x (2400 + 600 + 600)
    farm datasets --out /tmp/ds --sensors thumb,index --train 16 --val 4 --test 5
    farm datasets --out data/light --ranges '{"z_mm": [0.1, 1.8], "x_mm": [-0.8, 0.8]}'  # a narrower range
"""

from __future__ import annotations

import argparse
import json
import logging

from microtac_farm import FINGERS

log = logging.getLogger("farm.collect")


def _sensors(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in names if s not in FINGERS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown sensor(s) {unknown or text!r}; "
                                         f"choose from {','.join(FINGERS)}")
    return names


def _positive(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text} must be >= 0")
    return value


def cmd_collect(args) -> int:
    from tqdm import tqdm

    from microtac_farm.sim.collection.datasets import collect_split, run_collection

    bar = tqdm(total=args.n, unit="sample", desc=f"collect {args.sensor}", disable=args.no_progress)

    def progress(done: int, _total: int) -> None:
        bar.update(done - bar.n)

    try:
        if args.split_seed is None:
            summary = run_collection(args.out, args.sensor, args.n, args.seed, progress=progress)
        else:
            summary = collect_split(args.out, args.sensor, args.n, args.seed, args.split_seed,
                                    args.val_fraction, progress=progress)
    finally:
        bar.close()
    if summary["resumed_at"] > 1:
        log.info("resumed %s at sample %d", summary["out"], summary["resumed_at"])
    if summary["collected"]:
        log.info("collected %d samples in %.1f s (%.4f s per sample) into %s", summary["collected"],
                 summary["seconds"], summary["s_per_sample"], summary["out"])
    else:
        log.info("%s already holds %d samples: nothing to do", summary["out"], args.n)
    if "split" in summary:
        s = summary["split"]
        log.info("split %d train / %d val (seed %d) into %s/train and %s/val", s["n_train"], s["n_val"],
                 s["split_seed"], args.out, args.out)
    return 0


def _ranges(text: str):
    """``--ranges`` JSON: {"z_mm": [lo, hi], ...}; keys left out keep the paper's ranges."""
    import dataclasses

    from microtac_farm.common.errors import ConfigError
    from microtac_farm.sim.collection.protocol import DEFAULT_RANGES, POSE_KEYS

    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not JSON ({exc.msg} at character {exc.pos})") from exc
    if not isinstance(raw, dict):
        raise argparse.ArgumentTypeError("must be a JSON object, e.g. '{\"z_mm\": [0.1, 1.8]}'")
    unknown = sorted(set(raw) - set(POSE_KEYS))
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown key(s) {unknown}; choose from {list(POSE_KEYS)}")
    values = {}
    for k, v in raw.items():
        if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v)):
            raise argparse.ArgumentTypeError(f"{k} must be [low, high], got {v!r}")
        values[k] = (float(v[0]), float(v[1]))
    try:
        return dataclasses.replace(DEFAULT_RANGES, **values)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def cmd_datasets(args) -> int:
    from microtac_farm.sim.collection.datasets import build_datasets, summary_text
    from microtac_farm.sim.collection.protocol import DEFAULT_RANGES

    summary = build_datasets(args.out, args.sensors, n_train=args.train, n_val=args.val, n_test=args.test,
                             seed=args.seed, split_seed=args.split_seed, workers=args.workers,
                             show_progress=not args.no_progress, ranges=args.ranges or DEFAULT_RANGES)
    print(summary_text(summary))
    if args.json:
        print(json.dumps(summary, indent=2))
    return 0


def register(subparsers) -> None:
    """Add this package's subcommands (``collect``, ``datasets``) to the `farm` command's subparsers."""
    c = subparsers.add_parser(
        "collect", help="collect one sensor's pose/force dataset on the simulated rig (resumable)",
        description="Tap and shear at random poses (the paper's ranges), pair each frame with the "
                    "filtered FT force, write OUT in the lab layout. Rerun with the same arguments to "
                    "resume after an interruption.")
    c.add_argument("--sensor", required=True, choices=FINGERS, help="which fingertip's twin")
    c.add_argument("--n", type=_positive, default=3000, help="samples to collect (default 3000)")
    c.add_argument("--out", required=True, help="collection folder (created, or resumed)")
    c.add_argument("--seed", type=int, default=0, help="pose and noise seed (default 0)")
    c.add_argument("--split-seed", type=int, default=None, metavar="S",
                   help="collect into OUT/trainval, then split it at random (seed S) into OUT/train "
                        "and OUT/val")
    c.add_argument("--val-fraction", type=float, default=0.2, help="with --split-seed (default 0.2)")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    c.set_defaults(func=cmd_collect)

    d = subparsers.add_parser(
        "datasets", help="every fingertip's train/val/test datasets, in parallel (resumable)",
        description="For each sensor: OUT/<sensor>/trainval (one collection of train+val samples) "
                    "split at random into OUT/<sensor>/train and val, and OUT/<sensor>/test (a "
                    "separate collection, seed + 1000). Writes OUT/datasets_summary.json.")
    d.add_argument("--out", required=True, help="root folder of the datasets")
    d.add_argument("--sensors", type=_sensors, default=list(FINGERS),
                   help=f"comma-separated (default {','.join(FINGERS)})")
    d.add_argument("--train", type=_positive, default=2400, help="training frames per sensor (paper 2400)")
    d.add_argument("--val", type=_positive, default=600, help="validation frames per sensor (paper 600)")
    d.add_argument("--test", type=_positive, default=600,
                   help="test frames per sensor, a separate set (paper 600)")
    d.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    d.add_argument("--seed", type=int, default=0, help="train/val pose seed; test uses seed + 1000")
    d.add_argument("--split-seed", type=int, default=0, help="seed of the train/val split (default 0)")
    d.add_argument("--ranges", type=_ranges, default=None, metavar="JSON",
                   help='pose ranges to sample, e.g. \'{"z_mm": [0.1, 1.8], "y_mm": [-0.8, 0.8]}\' '
                        "(mm, deg; keys left out keep the paper's ranges)")
    d.add_argument("--json", action="store_true", help="also print the summary JSON")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.set_defaults(func=cmd_datasets)
