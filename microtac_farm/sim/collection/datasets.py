"""Running collections: one sensor's (resumable), its 80/20 split, and all five sensors' datasets.

``run_collection`` ties the protocol to the writer; ``split_collection`` writes train/val folders
(hard links to the collection's images, so no pixels are copied); ``build_datasets`` makes, for each
fingertip, ``<finger>/trainval`` (one collection of train + val samples), its split into
``<finger>/train`` and ``<finger>/val``, and ``<finger>/test`` (a separate collection with another
seed), over worker processes, and writes ``datasets_summary.json``.

Example::

    run_collection("/tmp/index", "index", n=20, seed=1)      # resumes if /tmp/index exists
    build_datasets("/tmp/ds", ["index"], n_train=16, n_val=4, n_test=5, workers=1)
"""

from __future__ import annotations

import dataclasses
import json
import logging
import multiprocessing as mp
import os
import queue as queue_mod
import shutil
import time
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Callable, Optional, Union

import numpy as np

import microtac_farm
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.sim.collection.filtering import DEFAULT_FILTERS, FilterParams
from microtac_farm.sim.collection.interfaces import CollectionError
from microtac_farm.sim.collection.protocol import (
    DEFAULT_RANGES,
    DEFAULT_TAP,
    PoseRanges,
    TapParams,
    capture_reference,
    iter_samples,
)
from microtac_farm.sim.collection.simulated import make_simulated_rig, rig_description
from microtac_farm.sim.collection.writer import (
    CSV_FILE,
    DEFAULT_PROCESSING,
    PARAMS_FILE,
    CollectionWriter,
    check_resumable,
    write_json,
)

log = logging.getLogger(__name__)
TEST_SEED_OFFSET = 1000  # test collections use seed + 1000: poses unseen by train and val


def collection_params(sensor: str, seed: int, n: int, rig_description: dict,
                      ranges: PoseRanges = DEFAULT_RANGES, tap: TapParams = DEFAULT_TAP,
                      filters: FilterParams = DEFAULT_FILTERS,
                      processing: ProcessingConfig = DEFAULT_PROCESSING) -> dict:
    """What ``collect_params.json`` records (pure)."""
    return {"sensor": sensor, "seed": seed, "n": n, "ranges": dataclasses.asdict(ranges),
            "z_min_reason": "z starts above 0 so every sample touches the surface (see protocol.py)",
            "labels": ["pose_z", "pose_Rx", "pose_Ry", "fx_n", "fy_n", "fz_n"],
            "tap": dataclasses.asdict(tap), "filter": dataclasses.asdict(filters),
            "rig": rig_description, "processing": dataclasses.asdict(processing),
            "software_version": microtac_farm.__version__}


def run_collection(out: Union[str, os.PathLike], sensor: str, n: int, seed: int = 0,
                   ranges: PoseRanges = DEFAULT_RANGES, tap: TapParams = DEFAULT_TAP,
                   filters: FilterParams = DEFAULT_FILTERS,
                   progress: Optional[Callable[[int, int], None]] = None) -> dict:
    """Collect samples 1..n of ``sensor`` into ``out`` on the simulated rig, resuming a partial run.

    ``progress(done, n)`` is called once at the start and after every sample.
    """
    rig = make_simulated_rig(sensor, seed)
    params = collection_params(sensor, seed, n, rig.description, ranges, tap, filters)
    start, cpu = time.perf_counter(), time.process_time()
    with CollectionWriter(out, params) as writer:
        first = writer.next_index
        if progress:
            progress(min(first - 1, n), n)
        if not writer.has_reference:
            writer.write_reference(capture_reference(rig, tap))
        for sample in iter_samples(rig, seed, range(first, n + 1), ranges, tap, filters):
            writer.append(sample)
            if progress:
                progress(sample.index, n)
    seconds = time.perf_counter() - start
    collected = max(0, n - first + 1)
    return {"out": str(out), "sensor": sensor, "seed": seed, "n": n, "resumed_at": first,
            "collected": collected, "seconds": round(seconds, 3),
            "cpu_s": round(time.process_time() - cpu, 3),
            "s_per_sample": round(seconds / collected, 5) if collected else None}


def split_indices(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A seeded random split of 1..n: (train, val) indices, each sorted (pure).

    >>> [len(s) for s in split_indices(3000, 0.2, 0)]
    [2400, 600]
    """
    if not 0 <= val_fraction < 1:
        raise CollectionError(f"val fraction {val_fraction} must lie in [0, 1)")
    order = np.random.default_rng([int(seed), 0x5D1]).permutation(np.arange(1, n + 1))
    n_val = int(round(val_fraction * n))
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def _link(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def split_collection(src: Union[str, os.PathLike], train_dir: Union[str, os.PathLike],
                     val_dir: Union[str, os.PathLike], val_fraction: float = 0.2, seed: int = 0,
                     n: Optional[int] = None) -> dict:
    """Write ``train_dir`` and ``val_dir`` (lab layout) from the collection ``src``; redone from scratch.

    The subsets keep the collection's image names (``image_N.png``) and rows, so a label can be
    traced back to its sample; each folder gets the reference image and the JSON files too. Only
    the first ``n`` rows are split when given.
    """
    src = Path(src)
    lines = (src / CSV_FILE).read_text().splitlines()
    header, rows = lines[0], lines[1:] if n is None else lines[1:n + 1]
    train, val = split_indices(len(rows), val_fraction, seed)
    info = {"source": str(src), "val_fraction": val_fraction, "split_seed": seed}
    for name, folder, indices in (("train", Path(train_dir), train), ("val", Path(val_dir), val)):
        if folder.exists():
            if not (folder / "split_params.json").exists():
                raise CollectionError(f"{folder} exists and holds no split_params.json: not a split "
                                      "folder; move it away")
            shutil.rmtree(folder)
        (folder / "processed_images").mkdir(parents=True)
        for i in indices.tolist():
            _link(src / "processed_images" / f"image_{i}.png", folder / "processed_images" / f"image_{i}.png")
        if (src / "processed_images" / "image_0.png").exists():
            _link(src / "processed_images" / "image_0.png", folder / "processed_images" / "image_0.png")
        for js in src.glob("*.json"):
            shutil.copy2(js, folder / js.name)
        (folder / CSV_FILE).write_text("\n".join([header] + [rows[i - 1] for i in indices.tolist()]) + "\n")
        write_json(folder / "split_params.json", {**info, "subset": name, "n": len(indices)})
    return {**info, "n_train": len(train), "n_val": len(val)}


def collect_split(out: Union[str, os.PathLike], sensor: str, n: int, seed: int, split_seed: int,
                  val_fraction: float = 0.2, progress: Optional[Callable[[int, int], None]] = None,
                  ranges: PoseRanges = DEFAULT_RANGES) -> dict:
    """Collect into ``out/trainval`` and split it into ``out/train`` and ``out/val``."""
    out = Path(out)
    if (out / PARAMS_FILE).exists():
        raise CollectionError(f"{out} holds an unsplit collection: resume it without --split-seed, "
                              "or choose a new --out folder")
    summary = run_collection(out / "trainval", sensor, n, seed, ranges=ranges, progress=progress)
    summary["split"] = split_collection(out / "trainval", out / "train", out / "val", val_fraction,
                                        split_seed, n)
    return summary


_QUEUE: Optional[mp.Queue] = None


def _init_worker(q: mp.Queue) -> None:
    import cv2

    global _QUEUE
    _QUEUE = q
    cv2.setNumThreads(1)


def _job(kind: str, out: str, sensor: str, n: int, seed: int, split_seed: int, val_fraction: float,
         ranges: PoseRanges = DEFAULT_RANGES) -> dict:
    key, last = f"{sensor}/{kind}", [0]

    def report(done: int, _total: int) -> None:
        if _QUEUE is not None:
            _QUEUE.put((key, done - last[0]))
        last[0] = done

    if kind == "trainval":
        result = collect_split(out, sensor, n, seed, split_seed, val_fraction, report, ranges)
    else:
        result = run_collection(out, sensor, n, seed, ranges=ranges, progress=report)
    return {**result, "job": key}


def build_datasets(out: Union[str, os.PathLike], sensors: Sequence[str], n_train: int = 2400,
                   n_val: int = 600, n_test: int = 600, seed: int = 0, split_seed: int = 0,
                   workers: int = 2, show_progress: bool = True, ranges: PoseRanges = DEFAULT_RANGES) -> dict:
    """Every sensor's train/val/test datasets under ``out``, in ``workers`` processes; resumable.

    ``ranges``: the poses sampled (the paper's by default; a narrower set, e.g. the grasps'
    working range, for fine-tuning)."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    n_tv = n_train + n_val
    val_fraction = n_val / n_tv if n_tv else 0.0
    jobs = [("trainval", str(out / s), s, n_tv, seed, split_seed, val_fraction, ranges) for s in sensors]
    jobs += [("test", str(out / s / "test"), s, n_test, seed + TEST_SEED_OFFSET, 0, 0.0, ranges)
             for s in sensors]
    jobs.sort(key=lambda j: -j[3])  # longest first balances the workers
    for kind, folder, sensor, n, job_seed, *_ in jobs:  # refuse a mismatched folder before starting
        collection = Path(folder) / "trainval" if kind == "trainval" else Path(folder)
        check_resumable(collection, collection_params(sensor, job_seed, n, rig_description(sensor), ranges))
    start = time.perf_counter()
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    bar = tqdm(total=len(sensors) * (n_tv + n_test), unit="sample", disable=not show_progress,
               desc="datasets", smoothing=0.05)
    results = []
    with ProcessPoolExecutor(max_workers=max(1, workers), mp_context=ctx, initializer=_init_worker,
                             initargs=(q,)) as pool:
        pending = {pool.submit(_job, *job) for job in jobs}
        while pending:
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            results.extend(f.result() for f in done)
            _drain(q, bar)
    _drain(q, bar)
    bar.close()
    wall = time.perf_counter() - start
    collected = sum(r["collected"] for r in results)
    summary = {"out": str(out), "sensors": list(sensors), "train": n_train, "val": n_val, "test": n_test,
               "ranges": dataclasses.asdict(ranges),
               "seed": seed, "split_seed": split_seed, "workers": workers, "wall_s": round(wall, 2),
               "samples_collected": collected,
               "wall_s_per_sample": round(wall / collected, 5) if collected else None,
               "jobs": sorted(results, key=lambda r: r["job"]),
               "software_version": microtac_farm.__version__}
    summary["previous_runs"] = _previous_runs(out / "datasets_summary.json")
    write_json(out / "datasets_summary.json", summary)
    return summary


def _previous_runs(path: Path) -> list[dict]:
    """Earlier runs' summaries (a resumed run keeps the timing of the runs before it)."""
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return []
    runs = old.pop("previous_runs", [])
    return [*runs, old] if isinstance(runs, list) else [old]


def _drain(q: mp.Queue, bar) -> None:
    while True:
        try:
            _key, step = q.get_nowait()
        except queue_mod.Empty:
            return
        bar.update(step)


def summary_text(summary: dict) -> str:
    """A short human-readable line per job (for the CLI)."""
    lines = [f"{r['job']:<16} n={r['n']:<5} collected {r['collected']:<5} in {r['seconds']:.1f} s"
             for r in summary["jobs"]]
    lines.append(f"wall {summary['wall_s']:.1f} s for {summary['samples_collected']} samples "
                 f"({summary['workers']} workers); summary in {summary['out']}/datasets_summary.json")
    return "\n".join(lines)


__all__ = ["build_datasets", "collect_split", "collection_params", "run_collection",
           "split_collection", "split_indices", "summary_text"]
