"""What ``--record`` costs the control loop: the same short exp1 run on the embedded default with
and without it, alternately, and the recorder's own CPU time per frame.

    python benchmarks/bench_record.py --repeats 2

Prints, per run: the tick's own work (``tick_ms``, p50/p99), the loop's jitter p99, the ticks held
on stale readings, and with ``--record`` the recorder threads' CPU per frame and the frames kept.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ARGS = ["run", "exp1", "--trials", "1", "--masses", "100", "--inputs", "step", "--no-baselines"]


def one(record: bool, out: Path) -> dict:
    flags = ["--record"] if record else []
    cmd = [sys.executable, "-m", "control_pc.cli", *ARGS, "--out", str(out), *flags]
    subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=900)
    (run,) = (out / "exp1").iterdir()
    with open(run / "ticks.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    tick_ms = np.array([float(r["tick_ms"]) for r in rows if r.get("tick_ms")])
    loop = json.loads((run / "summary.json").read_text())["control_loop"]
    res = {"record": record, "ticks": len(rows), "held": sum(1 for r in rows if r.get("stale")),
           "tick_ms_p50": float(np.percentile(tick_ms, 50)), "tick_ms_p99": float(np.percentile(tick_ms, 99)),
           "jitter_p99_ms": loop.get("jitter_p99_ms")}
    if record:
        kept = json.loads((run / "record" / "recorded.json").read_text())["frames"]
        res["frames"] = sum(k["frames"] for k in kept.values())
        res["recorder_cpu_ms_per_frame"] = float(np.mean([k["cpu_ms_per_frame"] for k in kept.values()]))
    return res


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            for record in (False, True):
                r = one(record, Path(tmp) / f"{i}-{record}")
                print(json.dumps(r), flush=True)


if __name__ == "__main__":
    main()
