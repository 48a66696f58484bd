"""Ctrl-C (SIGINT) and SIGTERM to ``farm run``: the finished trials are summarised and plotted, the
last lines say "interrupted after N of M trials", and every child process is gone within 2 s."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def descendants(pid: int) -> set:
    """Every live process below ``pid`` (from /proc)."""
    parents = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            fields = stat.rsplit(")", 1)[1].split()
            if fields[0] != "Z":
                parents[int(entry)] = int(fields[1])
    out, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier} - out
        out |= frontier
    return out


def alive(pids: set) -> set:
    out = set()
    for p in pids:
        try:
            state = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            out.add(p)
    return out


def _start(args: list, out: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "control_pc.cli", "run", "exp1", *args, "--inputs", "step",
           "--no-baselines", "--out", str(out)]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_for_trials(out: Path, n: int, proc: subprocess.Popen, timeout_s: float) -> Path:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for trials in out.glob("exp1/*/trials.jsonl"):
            if len(trials.read_text().splitlines()) >= n:
                return trials.parent
        assert proc.poll() is None, proc.communicate()[0][-3000:]
        time.sleep(0.5)
    proc.kill()
    pytest.fail(f"no {n} finished trial(s) in {timeout_s:.0f} s: {proc.communicate()[0][-3000:]}")


def _interrupted_story(proc: subprocess.Popen, folder: Path, done: int, planned: int) -> str:
    output = proc.communicate(timeout=120)[0]
    assert proc.returncode == 130, output[-3000:]
    lines = output.strip().splitlines()
    assert lines[-1].startswith(f"interrupted after {done} of {planned} trials"), lines[-5:]
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["trials"] == done
    assert summary["planned_trials"] == planned
    assert f"interrupted after {done} of {planned} trials" in (folder / "summary.md").read_text()
    return output


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sigint_to_a_lockstep_run_summarises_the_finished_trials(tmp_path):
    proc = _start(["--rig", "lockstep", "--trials", "1", "--masses", "100", "200"], tmp_path)
    folder = _wait_for_trials(tmp_path, 1, proc, 600)
    proc.send_signal(signal.SIGINT)
    _interrupted_story(proc, folder, 1, 2)
    assert (folder / "exp1_results.png").is_file()  # the finished trial's figure


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sigterm_to_a_lockstep_run_ends_it_as_ctrl_c_does(tmp_path):
    proc = _start(["--rig", "lockstep", "--trials", "1", "--masses", "100"], tmp_path)
    deadline = time.monotonic() + 200
    while time.monotonic() < deadline and not list(tmp_path.glob("exp1/*/ticks.csv")):
        time.sleep(0.5)
    time.sleep(3.0)  # into the trial
    folder = next(tmp_path.glob("exp1/*"))
    proc.send_signal(signal.SIGTERM)
    _interrupted_story(proc, folder, 0, 1)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sigint_to_an_embedded_run_stops_every_child_within_2_s(tmp_path):
    proc = _start(["--trials", "1", "--masses", "100", "200"], tmp_path)
    folder = _wait_for_trials(tmp_path, 1, proc, 700)
    children = descendants(proc.pid)
    assert len(children) >= 7  # name server, world, five sensor nodes
    proc.send_signal(signal.SIGINT)
    sent = time.monotonic()
    while alive(children) and time.monotonic() - sent < 2.0:
        time.sleep(0.05)
    left = alive(children)
    for p in left:  # do not leave them to the next test
        os.kill(p, signal.SIGKILL)
    assert not left, f"{len(left)} of {len(children)} children still running 2 s after SIGINT"
    _interrupted_story(proc, folder, 1, 2)
