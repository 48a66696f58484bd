"""The embedded default: a name server, five sensor nodes and the farm client, all on this machine.

``farm demo`` starts them as separate processes (as on the rig) and restarts one that dies
(``RestartPolicy``, docs/reliability.md), shows the farm's live status, samples
what a 60 Hz control loop would see (age, rate, SSIM of every finger at every tick), and writes the
run folder ``outputs/demo/<timestamp>/``: ``config.json`` (resolved), ``log.txt`` and the nodes'
logs, ``ticks.csv``, ``summary.json`` and ``farm_timing.png``.

Example::

    farm demo --duration 20
"""

from __future__ import annotations

import csv
import json
import logging
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np

from control_pc.farm.client import SensorFarm
from control_pc.launcher import LocalFarm, RestartPolicy
from control_pc.status import format_table
from microtac_farm import FINGERS, resources
from microtac_farm.common.errors import FarmError
from microtac_farm.common.runs import run_folder
from microtac_farm.common.timing import CycleTimer
from microtac_farm.node.config import load_sensor_config

log = logging.getLogger(__name__)


def default_configs_dir() -> Path:
    """``configs/sensors`` of the working folder if it has one, else of the data root."""
    return resources.user_path("configs/sensors")


def load_farm_configs(configs_dir: Path) -> dict:
    configs = {}
    for finger in FINGERS:
        path = configs_dir / f"{finger}.yaml"
        cfg = load_sensor_config(path)
        if cfg.source.type == "replay" and not Path(cfg.source.path).is_dir():
            raise FarmError(
                f"{path}: replays {cfg.source.path}, which is not on this machine; the default "
                "configs replay the twin's committed recordings (regenerate them with "
                "`farm twin-record --out recordings`)")
        configs[finger] = (path, cfg)
    return configs


def _percentiles(values, ps=(50, 99)) -> dict:
    arr = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if arr.size == 0:
        return {f"p{p}": None for p in ps}
    return {f"p{p}": float(np.percentile(arr, p)) for p in ps}


def summarise(rows: list[dict], fingers: list[str], duration_s: float) -> dict:
    out = {"duration_s": duration_s, "ticks": len(rows) // max(1, len(fingers)), "fingers": {}}
    for f in fingers:
        mine = [r for r in rows if r["finger"] == f]
        fresh = [r for r in mine if not r["stale"]]
        indices = [r["frame_index"] for r in mine if r["frame_index"] is not None]
        out["fingers"][f] = {
            "rate_hz": _percentiles([r["rate_hz"] for r in fresh]),
            "age_ms": _percentiles([r["age_ms"] for r in fresh]),
            "latency_at_arrival_ms": _percentiles([r["latency_ms"] for r in fresh]),
            "stale_fraction": 1 - len(fresh) / len(mine) if mine else None,
            "new_frames_seen": len(set(indices)),
            "ssim": _percentiles([r["ssim"] for r in fresh], (1, 50, 99)),
        }
    return out


def plot_timing(rows: list[dict], fingers: list[str], path: Path) -> None:
    """Rate over time, the distributions of age and node latency, and SSIM over the last seconds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    (ax_rate, ax_age), (ax_lat, ax_ssim) = axes
    t_end = max((r["t_s"] for r in rows), default=0.0)
    for f in fingers:
        mine = [r for r in rows if r["finger"] == f]
        fresh = [r for r in mine if not r["stale"]]
        ax_rate.plot([r["t_s"] for r in mine], [r["rate_hz"] for r in mine], label=f, lw=1)
        ages = [r["age_ms"] for r in fresh if r["age_ms"] is not None]
        lats = [r["latency_ms"] for r in fresh if r["latency_ms"] is not None]
        ax_age.hist(ages, bins=np.linspace(0, 40, 81), histtype="step", label=f)
        ax_lat.hist(lats, bins=np.linspace(0, 10, 101), histtype="step", label=f)
        tail = [r for r in mine if r["t_s"] >= t_end - 3.0 and r["ssim"] is not None]
        ax_ssim.plot([r["t_s"] for r in tail], [r["ssim"] for r in tail], lw=1, label=f)
    ax_rate.set(xlabel="time (s)", ylabel="rate (Hz)", title="readings per second, per finger")
    ax_age.set(xlabel="age of the newest reading (ms)", ylabel="ticks",
               title="age as a 60 Hz control loop sees it")
    ax_lat.set(xlabel="capture -> reply on the node (ms)", ylabel="ticks", title="node latency")
    ax_ssim.set(xlabel="time (s)", ylabel="SSIM vs reference", title="SSIM, last 3 s")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Sensor farm as seen by the control PC")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_demo(duration_s: float = 20.0, configs_dir: Optional[str] = None, ns_port: int = 9090,
             base_port: int = 9101, out_root: str = "outputs", live: bool = True,
             sample_hz: float = 60.0, view: Optional[str] = None) -> int:
    configs = load_farm_configs(Path(configs_dir) if configs_dir else default_configs_dir())
    folder = run_folder(out_root, "demo")
    handler = logging.FileHandler(folder / "log.txt")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s"))
    logging.getLogger().addHandler(handler)
    descriptions = sorted({cfg.description or cfg.source.type for _p, cfg in configs.values()})
    print("microtac-farm embedded default: name server + five sensor nodes + farm client on 127.0.0.1")
    for d in descriptions:
        print(f"  nodes are {d}")
    print(f"  run folder: {folder}")
    (folder / "config.json").write_text(json.dumps({
        "command": "demo", "duration_s": duration_s, "ns": f"127.0.0.1:{ns_port}",
        "sample_hz": sample_hz,
        "sensors": {f: {"config_path": str(p), "port": base_port + i, **cfg.to_dict()}
                    for i, (f, (p, cfg)) in enumerate(configs.items())},
    }, indent=2))

    rows: list[dict] = []
    fingers = list(configs)
    with LocalFarm(ns_port=ns_port, log_dir=folder / "logs", supervise=RestartPolicy()) as local:
        local.start_name_server()
        for i, (finger, (path, _cfg)) in enumerate(configs.items()):
            local.start_node(str(path), port=base_port + i, finger=finger, wait=False)
        with SensorFarm("127.0.0.1", ns_port) as farm:
            if not farm.wait_for(fingers, timeout_s=30):
                print(format_table(farm.status()))
                raise FarmError(f"not every node delivered readings within 30 s; see {folder / 'logs'}")
            live_view = _demo_view(view, folder, fingers, base_port)
            timer = CycleTimer(1.0 / sample_hz)
            t0 = time.monotonic()
            last_print = 0.0
            with open(folder / "ticks.csv", "w", newline="") as fh:
                writer = csv.DictWriter(fh, ["t_s", "finger", "frame_index", "rate_hz", "age_ms",
                                             "latency_ms", "ssim", "stale", "reason"])
                writer.writeheader()
                try:
                    while duration_s <= 0 or time.monotonic() - t0 < duration_s:
                        now = timer.wait()
                        statuses = farm.status()
                        for s in statuses:
                            r = s.reading
                            row = {"t_s": round(now - t0, 4), "finger": s.finger,
                                   "frame_index": r.frame_index if r else None,
                                   "rate_hz": round(s.rate_hz, 2),
                                   "age_ms": None if s.age_ms is None else round(s.age_ms, 3),
                                   "latency_ms": None if r is None else round(r.node_latency_s * 1e3, 3),
                                   "ssim": None if r is None or r.ssim is None else round(r.ssim, 5),
                                   "stale": s.stale, "reason": s.reason}
                            rows.append(row)
                            writer.writerow(row)
                        if live_view is not None:
                            live_view.tick(_view_row(now - t0, statuses))
                        if live and now - last_print > 0.5:
                            last_print = now
                            fh.flush()
                            _print_live(statuses, now - t0, duration_s)
                except KeyboardInterrupt:
                    print("\ninterrupted; writing what was recorded")
                finally:
                    if live_view is not None:
                        live_view.close()
            elapsed = time.monotonic() - t0
        deaths = [e.describe(t0) for e in local.events]
    summary = summarise(rows, fingers, elapsed)
    summary["services"] = deaths  # each node or name server that died, and its restart
    summary["sampler"] = timer.stats()
    (folder / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_timing(rows, fingers, folder / "farm_timing.png")
    logging.getLogger().removeHandler(handler)
    handler.close()
    print(format_summary(summary))
    for line in deaths:
        print(f"  {line}")
    kept = ", view.rrd" if view else ""
    print(f"wrote {folder}/ (config.json, log.txt, logs/, ticks.csv, summary.json, farm_timing.png{kept})")
    return 0


def _demo_view(mode: Optional[str], folder: Path, fingers: list, base_port: int):
    """The live view of the demo (``--view``): each node's images, SSIM and forces."""
    if mode is None:
        return None
    from control_pc.view.live import RunView, attach_node_images

    view = RunView(folder, "demo", mode=mode)
    attach_node_images(view, {f: f"PYRO:microtac.sensor.{f}@127.0.0.1:{base_port + i}"
                              for i, f in enumerate(fingers)})
    if view.url:
        print(f"view: open {view.url} in a browser")
    return view


def _view_row(t_s: float, statuses) -> dict:
    """A sample of the farm as a tick-log row (the live view's columns)."""
    row: dict = {"time_s": t_s, "trial": "demo", "phase": ""}
    for s in statuses:
        r = s.reading
        if r is None:
            continue
        row[f"{s.finger}_ssim"] = r.ssim
        for k, v in (r.predictions or {}).items():
            row[f"{s.finger}_{k}"] = v
    return row


def _print_live(statuses, elapsed_s: float, duration_s: float) -> None:
    head = f"t = {elapsed_s:5.1f} s" + (f" / {duration_s:.0f} s" if duration_s > 0 else "")
    if sys.stdout.isatty():
        print("\033[2J\033[H" + head + "\n" + format_table(statuses), flush=True)
    elif int(elapsed_s * 2) % 10 == 0:  # every ~5 s when logged to a file
        print(head + "\n" + format_table(statuses), flush=True)


def format_summary(summary: dict) -> str:
    lines = [f"summary over {summary['duration_s']:.1f} s ({summary['ticks']} ticks of the sampler;"
             " age: of the newest reading when a 60 Hz loop looks; lat: capture -> reply on the node):",
             f"{'finger':<8} {'rate p50':>9} {'age p50':>9} {'age p99':>9} {'lat p50':>9} {'lat p99':>9}"
             f" {'stale':>7} {'frames':>7}"]
    for f, s in summary["fingers"].items():
        def fmt(v, unit=""):
            return f"{v:.1f}{unit}" if v is not None else "-"
        lines.append(f"{f:<8} {fmt(s['rate_hz']['p50'], ' Hz'):>9} {fmt(s['age_ms']['p50'], ' ms'):>9}"
                     f" {fmt(s['age_ms']['p99'], ' ms'):>9}"
                     f" {fmt(s['latency_at_arrival_ms']['p50'], ' ms'):>9}"
                     f" {fmt(s['latency_at_arrival_ms']['p99'], ' ms'):>9}"
                     f" {100 * (s['stale_fraction'] or 0):6.1f}%"
                     f" {s['new_frames_seen']:>7}")
    return "\n".join(lines)
