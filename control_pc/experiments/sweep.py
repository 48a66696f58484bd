"""``farm sweep exp1|exp2``: the paper's criteria over a seeded random sample of conditions and
worlds, in lock-step, each case in its own process; a table of every case, the pass rate per axis
(binned) and over every pair of axes, and heat maps of both.

A case is one trial (exp1: a step or a ramp of some rice; exp2: a fill and a pour) on a world whose
parameters are the defaults times a factor per axis, drawn uniformly (``AXES``):

- conditions: exp1 rice 50-350 g, step or ramp; exp2 rice 100-300 g, pour angle 90-150 deg;
- the world: the cup's friction, its wall stiffness (both branches), its crush force (empty and
  full), the hand's motor lag and its servo creep (the droop under load its position loop winds
  back), each times 0.75-1.25 (``--spread``); the fingertips' shear scale 0.7-1.0 (the share of the
  shear they read); the readings' latency one to three frames.

The fingertips are the lock-step rig's oracle (the world's forces, SSIM from rendered frames) with
white noise of the shipped models' size, so the shear scale is exactly the read / true;
``--models`` runs the shipped models instead (the scale then multiplies their own reading).

Runs on ``concurrent.futures`` (``--workers`` processes, default the cores), or on an existing
Dask or Ray cluster (``--backend dask|ray --address ...``) where that package is installed.

Example::

    farm sweep exp1 --cases 40 --seed 1 --workers 2
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import os
import time
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from microtac_farm.common.errors import ConfigError

log = logging.getLogger(__name__)

#: the shipped models' noise in a fingertip's shear, frame to frame (0.5-1.2 mN in Fy)
MODEL_NOISE_N = 0.001

#: the world's axes: name -> the parameters (section, field) a case's factor multiplies
WORLD_AXES = {
    "friction": [("cup", "friction")],
    "cup_stiffness": [("cup", "wall_stiffness_n_per_mm"), ("cup", "relax_stiffness_n_per_mm")],
    "crush_force": [("cup", "crush_empty_n"), ("cup", "crush_full_n")],
    "hand_lag": [("hand", "motor_time_constant_s")],
    "hand_creep": [("hand", "servo_droop_ticks_per_n")],
}
#: the conditions' ranges per experiment (uniform), and the fingertips' axes
CONDITIONS = {"exp1": {"mass_g": (50.0, 350.0)},
              "exp2": {"mass_g": (100.0, 300.0), "gamma_deg": (90.0, 150.0)}}
SHEAR_SCALE = (0.7, 1.0)
LATENCY_FRAMES = (1, 2, 3)


def axes(exp: str) -> list[str]:
    """The axes a case of ``exp`` varies, in the tables' order."""
    first = ["mass_g", "input"] if exp == "exp1" else ["mass_g", "gamma_deg"]
    return [*first, *WORLD_AXES, "shear_scale", "latency_frames"]


def sample_cases(exp: str, n: int, seed: int, spread: float = 0.25,
                 inputs: tuple[str, ...] = ("step", "ramp")) -> list[dict]:
    """``n`` cases drawn uniformly under ``seed``: conditions (exp1: one of ``inputs``), the world's
    factors, the fingertips'."""
    if exp not in CONDITIONS:
        raise ConfigError(f"sweep: experiment must be one of {sorted(CONDITIONS)}, got {exp!r}")
    if n < 1:
        raise ConfigError(f"sweep: --cases must be >= 1, got {n}")
    if not inputs or set(inputs) - {"step", "ramp"}:
        raise ConfigError(f"sweep: --inputs must be step and/or ramp, got {list(inputs)}")
    if not 0 <= spread < 1:
        raise ConfigError(f"sweep: --spread must be in [0, 1), got {spread:g}")
    rng = np.random.default_rng([int(seed), 21])
    cases = []
    for i in range(n):
        case = {"case": i, "exp": exp, "seed": int(rng.integers(0, 2**30))}
        for name, (lo, hi) in CONDITIONS[exp].items():
            case[name] = float(rng.uniform(lo, hi))
        if exp == "exp1":
            case["input"] = str(rng.choice(list(inputs)))
        for name in WORLD_AXES:
            case[name] = float(rng.uniform(1 - spread, 1 + spread))
        case["shear_scale"] = float(rng.uniform(*SHEAR_SCALE))
        case["latency_frames"] = int(rng.choice(LATENCY_FRAMES))
        cases.append(case)
    return cases


def world_overrides(case: dict) -> dict:
    """The world config's overrides for a case: each world axis's parameters times its factor."""
    from microtac_farm.sim.world.params import WorldParams

    defaults = WorldParams()
    out: dict = {}
    for name, fields in WORLD_AXES.items():
        for section, key in fields:
            out.setdefault(section, {})[key] = getattr(getattr(defaults, section), key) * float(case[name])
    return out


def run_case(case: dict, oracle: bool = True, runtime: str = "onnx", ticks_path: Optional[str] = None,
             gains_path: Optional[str] = None) -> dict:
    """One case, in this process: a lock-step rig on the case's world, one trial, its metrics."""
    from control_pc.control.lockstep import LockstepFingertips, LockstepRig, sensor_configs
    from control_pc.control.loop import LoopConfig
    from control_pc.controllers import load_gains
    from control_pc.experiments import procedures as proc
    from control_pc.experiments.config import load_experiment_config
    from control_pc.experiments.recording import TickLog
    from control_pc.experiments.rig import Idle, LockstepExperimentRig
    from control_pc.experiments.runner import with_shipped_models
    from microtac_farm import resources
    from microtac_farm.sim.world.api import WorldAPI
    from microtac_farm.sim.world.experimenter import WorldExperimenter
    from microtac_farm.sim.world.params import load_world_params
    from microtac_farm.sim.world.world import World

    t0 = time.monotonic()
    exp = case["exp"]
    api = WorldAPI(World(load_world_params(overrides=world_overrides(case))))
    live = sensor_configs(resources.data_path("configs", "sensors", "live"))
    tips = LockstepFingertips(api, configs=None if oracle else with_shipped_models(live, runtime),
                              oracle=oracle, processing=live["index"].processing, seed=case["seed"],
                              latency_ticks=int(case["latency_frames"]),
                              oracle_noise_n=MODEL_NOISE_N if oracle else 0.0,
                              shear_scale=float(case["shear_scale"]))
    experimenter = WorldExperimenter(api)
    ticklog = TickLog(Path(ticks_path) if ticks_path else Path(os.devnull), experimenter)
    rig = LockstepExperimentRig(LockstepRig(api, tips, Idle(), LoopConfig(), on_tick=ticklog), experimenter)
    gains = load_gains(gains_path)
    try:
        if exp == "exp1":
            cfg = load_experiment_config("exp1", overrides={"seed": case["seed"], "baselines": False})
            result = proc.exp1_trial(rig, ticklog, cfg, gains, round(case["mass_g"], 1), case["input"], 0)
        else:
            cfg = load_experiment_config("exp2", overrides={
                "seed": case["seed"], "mass_g": round(case["mass_g"], 1),
                "gamma_deg": round(case["gamma_deg"], 1), "baselines": False})
            result = proc.exp2_trial(rig, ticklog, cfg, gains, 0)
    finally:
        ticklog.close()
    return {**case, **{k: v for k, v in result.items() if k not in case}, "wall_s": time.monotonic() - t0}


# ---- backends ----------------------------------------------------------------------------------
def _local(job: Callable, cases: list[dict], workers: int) -> Iterable[dict]:
    import multiprocessing

    # spawn: each case a fresh interpreter, none inheriting another's threads (ONNX Runtime's)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        futures = [pool.submit(job, c) for c in cases]
        for f in as_completed(futures):
            yield f.result()
    except BaseException:  # interrupted, or the caller stopped early: stop the cases under way too
        for process in multiprocessing.active_children():
            process.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _dask(job: Callable, cases: list[dict], address: Optional[str]) -> Iterable[dict]:
    try:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed
    except ImportError as exc:
        raise ConfigError("--backend dask needs dask.distributed (pip install 'dask[distributed]')") from exc
    with Client(address) if address else Client(processes=True) as client:
        for f in dask_completed([client.submit(job, c, pure=False) for c in cases]):
            yield f.result()


def _ray(job: Callable, cases: list[dict], address: Optional[str]) -> Iterable[dict]:
    try:
        import ray
    except ImportError as exc:
        raise ConfigError("--backend ray needs ray (pip install ray)") from exc
    ray.init(address=address or None, ignore_reinit_error=True)
    remote = ray.remote(_call)  # ray wraps functions and classes, not a callable object
    pending = [remote.remote(job, c) for c in cases]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        yield ray.get(done[0])


def _call(job: Callable, case: dict) -> dict:
    return job(case)


class _Job:
    """``run_case`` with the sweep's fingertips and gains (picklable, for every backend)."""

    def __init__(self, oracle: bool, runtime: str, gains_path: Optional[str], ticks_dir: Optional[str]):
        self.oracle, self.runtime, self.gains_path, self.ticks_dir = oracle, runtime, gains_path, ticks_dir

    def __call__(self, case: dict) -> dict:
        ticks = str(Path(self.ticks_dir) / f"case-{case['case']:04d}.csv") if self.ticks_dir else None
        return run_case(case, self.oracle, self.runtime, ticks, self.gains_path)


# ---- tables ------------------------------------------------------------------------------------
def axis_bins(rows: list[dict], exp: str, axis: str, bins: int = 4,
              spread: float = 0.25) -> list[tuple[str, float, float, list[int]]]:
    """The bins of one axis: ``(label, lo, hi, indices of the rows in it)``; a world factor's bins
    split 1 +- ``spread`` in ``bins`` equal parts (the last one holds its upper edge), a choice axis
    (input, latency) has a bin per value that occurs."""
    if bins < 1:
        raise ConfigError(f"sweep: --bins must be >= 1, got {bins}")
    if axis in ("input", "latency_frames"):
        return [(str(v), v, v, [i for i, r in enumerate(rows) if r[axis] == v])
                for v in sorted({r[axis] for r in rows})]
    lo, hi = _range(exp, axis, spread)
    edges = np.linspace(lo, hi, bins + 1)
    return [(f"{edges[b]:.3g}-{edges[b + 1]:.3g}", float(edges[b]), float(edges[b + 1]),
             [i for i, r in enumerate(rows)
              if edges[b] <= r[axis] < edges[b + 1] or (b == bins - 1 and r[axis] == hi)])
            for b in range(bins)]


def binned_pass_rates(rows: list[dict], exp: str, bins: int = 4, spread: float = 0.25) -> list[dict]:
    """Per axis, the cases in each of ``bins`` equal bins of the range the axis is drawn from (a
    world factor: 1 +- ``spread``; a choice axis: each value), and how many passed."""
    out = []
    for axis in axes(exp):
        for label, lo, hi, sel in axis_bins(rows, exp, axis, bins, spread):
            out.append({"axis": axis, "bin": label, "lo": lo, "hi": hi, "cases": len(sel),
                        "passed": sum(1 for i in sel if rows[i]["passed"])})
    for row in out:
        row["pass_rate"] = row["passed"] / row["cases"] if row["cases"] else None
    return out


def pair_pass_rates(rows: list[dict], exp: str, bins: int = 4, spread: float = 0.25) -> list[dict]:
    """For every pair of axes (in ``axes`` order, ``axis_a`` before ``axis_b``), the cases in each
    pair of their bins (``binned_pass_rates``' bins) and how many passed."""
    names = axes(exp)
    binned = {a: axis_bins(rows, exp, a, bins, spread) for a in names}
    out = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            for label_a, _, _, sel_a in binned[a]:
                for label_b, _, _, sel_b in binned[b]:
                    sel = set(sel_a) & set(sel_b)
                    passed = sum(1 for k in sel if rows[k]["passed"])
                    out.append({"axis_a": a, "bin_a": label_a, "axis_b": b, "bin_b": label_b,
                                "cases": len(sel), "passed": passed,
                                "pass_rate": passed / len(sel) if sel else None})
    return out


def _range(exp: str, axis: str, spread: float) -> tuple[float, float]:
    if axis in CONDITIONS[exp]:
        return CONDITIONS[exp][axis]
    if axis == "shear_scale":
        return SHEAR_SCALE
    return 1.0 - spread, 1.0 + spread


def write_csv(path: Path, rows: list[dict]) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys and not isinstance(r[k], (dict, list))]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def plot_pass_rates(path: Path, bins: list[dict], exp: str, title: str) -> Path:
    """The pass rate per axis and bin as a heat map (rows: axes; columns: bins), each cell with
    passed / cases."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = axes(exp)
    width = max(sum(1 for b in bins if b["axis"] == a) for a in names)
    grid = np.full((len(names), width), np.nan)
    fig, ax = plt.subplots(figsize=(1.6 * width + 3.0, 0.5 * len(names) + 1.6))
    for i, a in enumerate(names):
        for j, b in enumerate([b for b in bins if b["axis"] == a]):
            if b["cases"]:
                grid[i, j] = b["pass_rate"]
            ax.text(j, i, f"{b['bin']}\n{b['passed']}/{b['cases']}", ha="center", va="center", fontsize=7)
    image = ax.imshow(grid, cmap="RdYlGn", vmin=0.0, vmax=1.0, aspect="auto")
    ax.set_yticks(range(len(names)), [AXIS_LABELS.get(a, a) for a in names])
    ax.set_xticks(range(width), [f"bin {j + 1}" for j in range(width)])
    ax.set_title(title, fontsize=10)
    fig.colorbar(image, ax=ax, label="pass rate")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def plot_pair_pass_rates(path: Path, pairs: list[dict], exp: str, title: str) -> Path:
    """The pass rate over every pair of axes: a lower-triangular grid of small heat maps, the
    panel in row ``b`` and column ``a`` the pass rate in each pair of their bins (grey: no case),
    each cell with passed / cases."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = axes(exp)
    n = len(names)
    fig, grid = plt.subplots(n - 1, n - 1, figsize=(1.9 * (n - 1), 1.7 * (n - 1)), squeeze=False)
    image = None
    for row in range(1, n):
        for col in range(n - 1):
            ax = grid[row - 1][col]
            if col >= row:
                ax.axis("off")
                continue
            a, b = names[col], names[row]
            cells = [p for p in pairs if p["axis_a"] == a and p["axis_b"] == b]
            labels_a = list(dict.fromkeys(p["bin_a"] for p in cells))
            labels_b = list(dict.fromkeys(p["bin_b"] for p in cells))
            rates = np.full((len(labels_b), len(labels_a)), np.nan)
            for p in cells:
                i, j = labels_b.index(p["bin_b"]), labels_a.index(p["bin_a"])
                if p["cases"]:
                    rates[i, j] = p["pass_rate"]
                    ax.text(j, i, f"{p['passed']}/{p['cases']}", ha="center", va="center", fontsize=5)
            ax.set_facecolor("0.85")
            image = ax.imshow(rates, cmap="RdYlGn", vmin=0.0, vmax=1.0, aspect="auto", origin="lower")
            ax.set_xticks(range(len(labels_a)), labels_a if row == n - 1 else [], fontsize=5, rotation=90)
            ax.set_yticks(range(len(labels_b)), labels_b if col == 0 else [], fontsize=5)
            if row == n - 1:
                ax.set_xlabel(AXIS_LABELS.get(a, a), fontsize=7)
            if col == 0:
                ax.set_ylabel(AXIS_LABELS.get(b, b), fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.subplots_adjust(left=0.08, bottom=0.09, right=0.98, top=0.95, wspace=0.12, hspace=0.12)
    if image is not None:
        fig.colorbar(image, ax=grid[0][n - 2], label="pass rate", fraction=0.8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


AXIS_LABELS = {"mass_g": "rice (g)", "input": "input", "gamma_deg": "pour angle (deg)",
               "friction": "friction (x)", "cup_stiffness": "cup stiffness (x)",
               "crush_force": "crush force (x)", "hand_lag": "hand lag (x)", "hand_creep": "hand creep (x)",
               "shear_scale": "shear read / true", "latency_frames": "latency (frames)"}


def to_markdown(exp: str, rows: list[dict], bins: list[dict], meta: dict) -> str:
    passed = sum(1 for r in rows if r["passed"])
    lines = [f"# sweep {exp}: {passed}/{len(rows)} cases passed ({100 * passed / len(rows):.0f} %)", "",
             f"Seed {meta['seed']}, {len(rows)} cases, world factors 1 +- {meta['spread']:g},"
             f" fingertips: {meta['fingertips']}. The paper's criteria, per case: "
             + ("a step settles into +-0.05 N/s within 0.5 s, a ramp's error stays under 0.25 N/s to the"
                " trial's end; never dropped, never crushed." if exp == "exp1"
                else "never dropped, never crushed."),
             "", "| axis | bin | cases | passed | pass rate |", "|---|---|---|---|---|"]
    for b in bins:
        rate = "-" if b["pass_rate"] is None else f"{100 * b['pass_rate']:.0f} %"
        lines.append(f"| {b['axis']} | {b['bin']} | {b['cases']} | {b['passed']} | {rate} |")
    failed = [r for r in rows if not r["passed"]]
    if failed:
        lines += ["", "Failed cases:", ""]
        for r in failed:
            why = [k for k in ("dropped", "crushed") if r.get(k)]
            if exp == "exp1" and not why:
                why = [f"settling {_cell(r.get('settling_time_s'))} s" if r["input"] == "step"
                       else f"error to the end {_cell(r.get('max_error_to_end_n_per_s'))} N/s"]
            lines.append(f"- case {r['case']}: " + ", ".join(f"{a} {_cell(r[a])}" for a in axes(exp))
                         + f": {', '.join(why) or 'no grasp'}")
    return "\n".join(lines) + "\n"


def _cell(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


# ---- the command -------------------------------------------------------------------------------
def run_sweep(args) -> int:
    from tqdm import tqdm

    from microtac_farm import resources
    from microtac_farm.common.runs import run_folder

    workers = args.workers or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                               else (os.cpu_count() or 1))
    if workers < 1:
        raise ConfigError(f"sweep: --workers must be >= 1, got {workers}")
    if args.address and args.backend == "local":
        raise ConfigError("sweep: --address is a Dask or Ray cluster's; give it with --backend dask|ray")
    cases = sample_cases(args.exp, args.cases, args.seed, args.spread, tuple(args.inputs))
    gains = str(resources.user_path(args.gains)) if args.gains else None
    folder = run_folder(args.out, "sweep")
    ticks_dir = None
    if args.keep_ticks:
        ticks_dir = folder / "ticks"
        ticks_dir.mkdir()
    meta = {"experiment": args.exp, "cases": args.cases, "seed": args.seed, "spread": args.spread,
            "inputs": args.inputs if args.exp == "exp1" else None,
            "fingertips": "shipped models" if args.models else f"oracle + {MODEL_NOISE_N * 1000:g} mN noise",
            "backend": args.backend, "workers": workers, "gains": gains, "world_axes": WORLD_AXES,
            "conditions": CONDITIONS[args.exp], "shear_scale": SHEAR_SCALE, "latency_frames": LATENCY_FRAMES}
    (folder / "config.json").write_text(json.dumps(meta, indent=2))
    print(f"sweep {args.exp}: {len(cases)} cases on {args.backend} ({workers} workers), writing {folder}/")
    job = _Job(not args.models, args.runtime, gains, str(ticks_dir) if ticks_dir else None)
    if args.backend == "local":
        results = _local(job, cases, workers)
    elif args.backend == "dask":
        results = _dask(job, cases, args.address)
    else:
        results = _ray(job, cases, args.address)
    from control_pc.experiments.runner import interrupts_raise

    rows, interrupted = [], False
    restore = interrupts_raise()  # SIGTERM ends the sweep as Ctrl-C does: the cases under way stop
    try:
        with open(folder / "cases.jsonl", "w") as out, tqdm(total=len(cases), desc=f"sweep {args.exp}",
                                                             unit="case") as bar:
            for r in results:
                rows.append(r)
                out.write(json.dumps(r, default=_plain) + "\n")
                out.flush()
                bar.update()
                bar.set_postfix_str(f"{sum(1 for x in rows if x['passed'])}/{len(rows)} passed")
    except KeyboardInterrupt:
        interrupted = True
        if hasattr(results, "close"):
            results.close()  # the local backend's workers are stopped, not waited for
    finally:
        restore()
    if interrupted:
        print(f"sweep {args.exp}: interrupted after {len(rows)} of {len(cases)} cases; the finished ones"
              f" are in {folder}/")
        if not rows:
            return 130
    rows.sort(key=lambda r: r["case"])
    bins = binned_pass_rates(rows, args.exp, args.bins, args.spread)
    write_csv(folder / "cases.csv", rows)
    write_csv(folder / "pass_rates.csv", bins)
    passed = sum(1 for r in rows if r["passed"])
    plot_pass_rates(folder / "pass_rates.png", bins, args.exp,
                    f"sweep {args.exp}, seed {args.seed}: pass rate per axis ({passed}/{len(rows)} cases)")
    pairs = pair_pass_rates(rows, args.exp, args.bins, args.spread)
    write_csv(folder / "pass_rates_pairs.csv", pairs)
    plot_pair_pass_rates(folder / "pass_rates_pairs.png", pairs, args.exp,
                         f"sweep {args.exp}, seed {args.seed}: pass rate over pairs of axes"
                         f" ({passed}/{len(rows)} cases)")
    (folder / "summary.md").write_text(to_markdown(args.exp, rows, bins, meta))
    print((folder / "summary.md").read_text())
    print(f"wrote {folder}/ (config.json, cases.jsonl, cases.csv, pass_rates.csv, pass_rates.png,"
          " pass_rates_pairs.csv, pass_rates_pairs.png, summary.md)")
    if interrupted:
        return 130
    return 0 if passed == len(rows) else 1


def _plain(v):
    if hasattr(v, "item"):
        return v.item()
    if dataclasses.is_dataclass(v):
        return dataclasses.asdict(v)
    return str(v)


def register(subparsers) -> None:
    from microtac_farm.helpformat import HelpFormatter

    s = subparsers.add_parser("sweep",
                              help="the paper's criteria over a seeded sample of conditions and worlds",
                              formatter_class=HelpFormatter,
                              epilog="examples:\n  farm sweep exp1 --cases 40 --seed 1\n"
                                     "  farm sweep exp2 --cases 20 --seed 2 --backend dask --address"
                                     " tcp://10.0.0.5:8786")
    s.add_argument("exp", choices=sorted(CONDITIONS), help="the experiment whose criteria judge each case")
    s.add_argument("--cases", type=int, default=40, help="how many cases to draw (default 40)")
    s.add_argument("--seed", type=int, default=0, help="the sample's seed (tune on one, report on another)")
    s.add_argument("--spread", type=float, default=0.25,
                   help="the world's factors are drawn from 1 +- this (default 0.25)")
    s.add_argument("--inputs", nargs="+", choices=["step", "ramp"], default=["step", "ramp"],
                   help="exp1: the inputs a case is drawn from")
    s.add_argument("--bins", type=int, default=4, help="bins per axis in the tables and the heat map")
    s.add_argument("--workers", type=int, default=None, help="processes (default: the cores)")
    s.add_argument("--backend", choices=["local", "dask", "ray"], default="local",
                   help="local: concurrent.futures processes; dask / ray: an existing cluster's client")
    s.add_argument("--address", default=None, help="the Dask scheduler's or Ray cluster's address")
    s.add_argument("--models", action="store_true",
                   help="the shipped models in the fingertips (default: the oracle with the models' noise)")
    s.add_argument("--runtime", choices=["torch", "onnx"], default="onnx", help="with --models")
    s.add_argument("--gains", default=None, help="gains file (default configs/gains.yaml)")
    s.add_argument("--keep-ticks", action="store_true",
                   help="keep each case's tick log (ticks/case-NNNN.csv)")
    s.add_argument("--out", default="outputs", help="writes <out>/sweep/<timestamp>/")
    s.set_defaults(func=run_sweep)
