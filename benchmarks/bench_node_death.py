"""A fingertip's node dies mid-grasp: does the trial survive, and how long until the node is back?

- ``--rig lockstep``: the paper's trial on the simulated clock (shipped models, or ``--oracle``);
  the fingertip dies ``--after-s`` into the phase (exp1: the rice ramp, exp2: the pour) and is back
  ``--down-s`` later (default 3 s, about the embedded default's measured restart on two loaded
  cores). Prints each trial's outcome and how the loop ran meanwhile.
- ``--rig embedded``: ``farm run`` as a subprocess; the node's process is SIGKILLed (a real
  SIGKILL of a real node) ``--after-s`` into the phase and the supervisor restarts it. Prints the
  outcome, the summary's account of the death and the time from the SIGKILL to the first control
  tick that used the finger again.

Run::

    .venv/bin/python benchmarks/bench_node_death.py --rig lockstep --exp exp1 --trials 3
    .venv/bin/python benchmarks/bench_node_death.py --rig lockstep --exp exp2 --trials 3
    .venv/bin/python benchmarks/bench_node_death.py --rig embedded --exp exp1
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PHASE = {"exp1": "input", "exp2": "pour"}  # the phase the node dies in


def _children(pid: int) -> dict[int, str]:
    out = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
                cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if int(stat.split(")")[-1].split()[1]) == pid:
                out[int(entry.name)] = cmd
    return out


def embedded_run(exp: str, finger: str, after_s: float, out: Path, speed: float | None) -> dict:
    """``farm run`` with a real SIGKILL of ``finger``'s node ``after_s`` (simulated) into the phase."""
    import csv

    argv = [sys.executable, "-m", "control_pc.cli", "run", exp, "--trials", "1", "--no-baselines",
            "--out", str(out)]
    if exp == "exp1":
        argv += ["--inputs", "ramp", "--masses", "200"]
    if speed is not None:
        argv += ["--speed", str(speed)]
    run = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    killed_wall = None
    try:
        ticks_path = None
        phase_start = None
        while run.poll() is None and killed_wall is None:
            time.sleep(0.05)
            if ticks_path is None:
                found = list(out.glob(f"{exp}/*/ticks.csv"))
                ticks_path = found[0] if found else None
                continue
            with open(ticks_path, newline="") as fh:
                rows = [r for r in csv.DictReader(fh) if r.get("phase") == PHASE[exp]]
            if rows and phase_start is None:
                phase_start = float(rows[0]["time_s"])
            if rows and float(rows[-1]["time_s"]) - phase_start >= after_s:
                node = [p for p, cmd in _children(run.pid).items() if f"live/{finger}.yaml" in cmd
                        and "--standby" not in cmd]
                os.kill(node[0], signal.SIGKILL)
                killed_wall = time.monotonic()
        text, _ = run.communicate(timeout=900)
    finally:
        if run.poll() is None:
            run.kill()
    folder = next(out.glob(f"{exp}/*/"))
    if not (folder / "summary.json").is_file():
        raise SystemExit(f"farm run wrote no summary (exit code {run.returncode}):\n{text[-3000:]}")
    summary = json.loads((folder / "summary.json").read_text())
    config = json.loads((folder / "config.json").read_text())
    scale = float(config["speed"])
    back_wall = gone_wall = None
    with open(folder / "ticks.csv", newline="") as fh:
        for r in csv.DictReader(fh):
            t_wall = float(r["time_s"]) / scale  # the rig's clock is speed x time.monotonic()
            if killed_wall is None or t_wall < killed_wall or back_wall is not None:
                continue
            used = finger in r.get("fingers_used", "").split("+") and not r.get("stale")
            if gone_wall is None and not used:
                gone_wall = t_wall  # its last readings have gone stale
            elif gone_wall is not None and used:
                back_wall = t_wall
    logs = (folder / "processes").glob(f"sensor-{finger}.log")
    log_text = "".join(p.read_text(errors="replace") for p in logs)
    return {"returncode": run.returncode, "speed": scale, "passed": summary.get("passed"),
            "trials": summary.get("trials"), "services": summary.get("services"),
            "timing_warning": summary.get("timing_warning"), "readings": summary.get("readings"),
            "dropped": summary.get("dropped"), "crushed": summary.get("crushed"),
            "conditions": summary.get("conditions"),
            "kill_to_left_out_s": None if gone_wall is None else gone_wall - killed_wall,
            "kill_to_back_in_loop_s": None if back_wall is None else back_wall - killed_wall,
            "node_starts_logged": log_text.count("serving at"), "tail": text[-1500:]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", choices=["lockstep", "embedded"], default="lockstep")
    ap.add_argument("--exp", choices=["exp1", "exp2"], default="exp1")
    ap.add_argument("--finger", default="ring")
    ap.add_argument("--after-s", type=float, default=2.0, help="seconds into the ramp / pour")
    ap.add_argument("--down-s", type=float, default=3.0, help="lockstep: how long the fingertip is dead")
    ap.add_argument("--trials", type=int, default=3, help="lockstep: trials (seeds)")
    ap.add_argument("--oracle", action="store_true", help="lockstep: true forces instead of the models'")
    ap.add_argument("--speed", type=float, default=None, help="embedded: as farm run's --speed")
    ap.add_argument("--out", default="outputs/bench_node_death", help="embedded: where the run folder goes")
    args = ap.parse_args()
    if args.rig == "lockstep":
        from control_pc.experiments.faults import lockstep_trial

        for i in range(args.trials):
            r = lockstep_trial(args.exp, i, args.finger, args.after_s, args.down_s, args.oracle)
            keys = ("trial", "passed", "dropped", "crushed", "max_grasp_force_true_n", "crush_force_n",
                    "max_error_during_input_n_per_s", "killed_at_s", "revived_at_s", "degraded_ticks",
                    "held_ticks", "ticks", "fingers_used_while_dead")
            print(json.dumps({k: r.get(k) for k in keys}, default=str))
        return
    out = Path(args.out) / time.strftime("%Y%m%d-%H%M%S")
    r = embedded_run(args.exp, args.finger, args.after_s, out, args.speed)
    print(json.dumps({k: v for k, v in r.items() if k != "tail"}, indent=2, default=str))
    print(r["tail"])


if __name__ == "__main__":
    main()
