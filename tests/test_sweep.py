"""``farm sweep``: the seeded sample of conditions and worlds, each case's world, the binned pass
rates, and a tiny sweep run end to end in worker processes."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import time

import pytest

from control_pc.cli import main
from control_pc.experiments import sweep
from microtac_farm.common.errors import ConfigError
from microtac_farm.sim.world.params import WorldParams, load_world_params
from tests.helpers import PYTHON


def test_the_sample_is_seeded_and_within_its_ranges():
    a, b = sweep.sample_cases("exp1", 50, seed=3), sweep.sample_cases("exp1", 50, seed=3)
    assert a == b and a != sweep.sample_cases("exp1", 50, seed=4)
    for c in a:
        assert 50 <= c["mass_g"] <= 350 and c["input"] in ("step", "ramp")
        assert all(0.75 <= c[k] <= 1.25 for k in sweep.WORLD_AXES)
        assert 0.7 <= c["shear_scale"] <= 1.0 and c["latency_frames"] in (1, 2, 3)
    assert {c["input"] for c in a} == {"step", "ramp"} and {c["latency_frames"] for c in a} == {1, 2, 3}
    for c in sweep.sample_cases("exp2", 30, seed=0, spread=0.4):
        assert 100 <= c["mass_g"] <= 300 and 90 <= c["gamma_deg"] <= 150 and "input" not in c
        assert all(0.6 <= c[k] <= 1.4 for k in sweep.WORLD_AXES)
    assert {c["input"] for c in sweep.sample_cases("exp1", 10, 0, inputs=("step",))} == {"step"}


def test_bad_sweep_arguments_are_named():
    with pytest.raises(ConfigError, match="exp3"):
        sweep.sample_cases("exp3", 4, 0)
    with pytest.raises(ConfigError, match="--cases"):
        sweep.sample_cases("exp1", 0, 0)
    with pytest.raises(ConfigError, match="--spread"):
        sweep.sample_cases("exp1", 4, 0, spread=1.0)
    with pytest.raises(ConfigError, match="--inputs"):
        sweep.sample_cases("exp1", 4, 0, inputs=("pulse",))


def test_a_cases_world_is_the_defaults_times_its_factors():
    case = {"friction": 0.8, "cup_stiffness": 1.2, "crush_force": 0.75, "hand_lag": 1.25, "hand_creep": 1.1}
    params = load_world_params(overrides=sweep.world_overrides(case))
    d = WorldParams()
    assert params.cup.friction == pytest.approx(0.8 * d.cup.friction)
    assert params.cup.wall_stiffness_n_per_mm == pytest.approx(1.2 * d.cup.wall_stiffness_n_per_mm)
    assert params.cup.relax_stiffness_n_per_mm == pytest.approx(1.2 * d.cup.relax_stiffness_n_per_mm)
    assert params.cup.crush_force_n(0.0) == pytest.approx(0.75 * d.cup.crush_empty_n)
    assert params.cup.crush_force_n(0.3) == pytest.approx(0.75 * d.cup.crush_full_n)
    assert params.hand.motor_time_constant_s == pytest.approx(1.25 * d.hand.motor_time_constant_s)
    assert params.hand.servo_droop_ticks_per_n == pytest.approx(1.1 * d.hand.servo_droop_ticks_per_n)
    assert params.cup.mass_kg == d.cup.mass_kg  # what no axis names stays the default


def test_pass_rates_per_axis_bin_by_hand():
    rows = []
    for i, (mass, kind, ok) in enumerate([(60, "step", True), (120, "ramp", False), (200, "step", True),
                                          (340, "ramp", True), (350, "step", False)]):
        rows.append({"case": i, "mass_g": float(mass), "input": kind, "passed": ok, "shear_scale": 0.8,
                     "latency_frames": 1 + i % 2, **{k: 1.0 for k in sweep.WORLD_AXES}})
    bins = sweep.binned_pass_rates(rows, "exp1", bins=3)  # rice 50-150, 150-250, 250-350
    mass = [(b["cases"], b["passed"]) for b in bins if b["axis"] == "mass_g"]
    assert mass == [(2, 1), (1, 1), (2, 1)]  # 350 g falls in the last bin
    kinds = {b["bin"]: (b["cases"], b["passed"]) for b in bins if b["axis"] == "input"}
    assert kinds == {"ramp": (2, 1), "step": (3, 2)}
    latency = {b["bin"]: b["pass_rate"] for b in bins if b["axis"] == "latency_frames"}
    assert latency == {"1": pytest.approx(2 / 3), "2": 0.5}
    two = sweep.binned_pass_rates(rows, "exp1", bins=2, spread=0.2)
    friction = [b["bin"] for b in two if b["axis"] == "friction"]
    assert friction == ["0.8-1", "1-1.2"]  # the range drawn from, 1 +- spread
    with pytest.raises(ConfigError, match="--bins"):
        sweep.binned_pass_rates(rows, "exp1", bins=0)
    md = sweep.to_markdown("exp1", rows, bins, {"seed": 0, "spread": 0.25, "fingertips": "oracle"})
    assert md.startswith("# sweep exp1: 3/5 cases passed (60 %)") and "| input | ramp | 2 | 1 | 50 % |" in md
    assert "- case 1: mass_g 120, input ramp," in md and "- case 4: mass_g 350, input step," in md


def test_pass_rates_over_pairs_of_axes_by_hand():
    rows = []
    for i, (mass, kind, friction, ok) in enumerate([(60, "step", 0.8, True), (120, "ramp", 0.8, False),
                                                    (200, "step", 1.2, True), (340, "step", 1.2, False),
                                                    (350, "step", 0.8, True)]):
        rows.append({"case": i, "mass_g": float(mass), "input": kind, "passed": ok, "shear_scale": 0.8,
                     "latency_frames": 1 + i % 2, **{k: 1.0 for k in sweep.WORLD_AXES}, "friction": friction})
    pairs = sweep.pair_pass_rates(rows, "exp1", bins=2)  # rice 50-200, 200-350; friction 0.75-1, 1-1.25
    names = sweep.axes("exp1")
    assert {(p["axis_a"], p["axis_b"]) for p in pairs} == {
        (a, b) for i, a in enumerate(names) for b in names[i + 1:]}  # each pair once, in the axes' order
    cell = {(p["bin_a"], p["bin_b"]): (p["cases"], p["passed"]) for p in pairs
            if (p["axis_a"], p["axis_b"]) == ("mass_g", "friction")}
    assert cell == {("50-200", "0.75-1"): (2, 1), ("50-200", "1-1.25"): (0, 0),
                    ("200-350", "0.75-1"): (1, 1), ("200-350", "1-1.25"): (2, 1)}
    kinds = {(p["bin_a"], p["bin_b"]): p["pass_rate"] for p in pairs
             if (p["axis_a"], p["axis_b"]) == ("input", "latency_frames")}
    assert kinds == {("ramp", "1"): None, ("ramp", "2"): 0.0, ("step", "1"): 1.0,
                     ("step", "2"): 0.0}
    # every pair's cells hold every case once
    assert all(sum(p["cases"] for p in pairs if (p["axis_a"], p["axis_b"]) == (a, b)) == 5
               for i, a in enumerate(names) for b in names[i + 1:])


def _double_mass(case: dict) -> dict:
    return {**case, "mass_g": 2 * case["mass_g"], "pid": os.getpid()}


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_dask_backend_runs_every_case_on_an_existing_cluster():
    distributed = pytest.importorskip("dask.distributed")
    cases = sweep.sample_cases("exp1", 5, seed=2)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True,
                                  dashboard_address=None) as cluster:
        done = list(sweep._dask(_double_mass, cases, cluster.scheduler_address))
    assert sorted(r["case"] for r in done) == [0, 1, 2, 3, 4]
    by_case = {r["case"]: r for r in done}
    assert all(by_case[c["case"]]["mass_g"] == 2 * c["mass_g"] for c in cases)
    assert {r["pid"] for r in done} != {os.getpid()}  # in the cluster's worker, not here


def test_an_address_needs_a_cluster_backend(tmp_path, caplog):
    assert main(["sweep", "exp1", "--cases", "1", "--address", "tcp://x:1", "--out", str(tmp_path)]) == 2
    assert "--address" in caplog.text and not any(tmp_path.iterdir())


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_tiny_sweep_writes_its_tables_and_heat_map(tmp_path):
    code = main(["sweep", "exp1", "--cases", "2", "--inputs", "step", "--workers", "2", "--seed", "5",
                 "--out", str(tmp_path)])
    (folder,) = (tmp_path / "sweep").iterdir()
    for name in ("config.json", "cases.jsonl", "cases.csv", "pass_rates.csv", "pass_rates.png",
                 "pass_rates_pairs.csv", "pass_rates_pairs.png", "summary.md"):
        assert (folder / name).is_file(), name
    with open(folder / "cases.csv") as fh:
        cases = list(csv.DictReader(fh))
    assert [int(c["case"]) for c in cases] == [0, 1]
    drawn = sweep.sample_cases("exp1", 2, seed=5, inputs=("step",))
    for row, case in zip(cases, drawn):
        assert float(row["friction"]) == pytest.approx(case["friction"]) and row["input"] == "step"
        assert row["passed"] in ("True", "False") and float(row["settling_time_s"]) >= 0
        assert row["grasp_established"] == "True"  # each case ran a whole trial on its own world
    with open(folder / "pass_rates.csv") as fh:
        rates = list(csv.DictReader(fh))
    assert sum(int(r["cases"]) for r in rates if r["axis"] == "friction") == 2
    passed = sum(c["passed"] == "True" for c in cases)
    assert (code == 0) == (passed == 2)
    assert json.loads((folder / "config.json").read_text())["seed"] == 5


def _processes_with(marker: str) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/environ", "rb") as fh:
                if f"MICROTAC_TEST_MARK={marker}".encode() in fh.read().split(b"\0"):
                    found.append(int(entry))
        except OSError:
            continue
    return found


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_terminated_sweep_stops_its_workers_and_keeps_the_cases_it_finished(tmp_path):
    marker = f"sweep-{os.getpid()}-{time.monotonic_ns()}"
    env = dict(os.environ, MICROTAC_TEST_MARK=marker)
    proc = subprocess.Popen([PYTHON, "-m", "control_pc.cli", "sweep", "exp1", "--cases", "8", "--inputs",
                             "step", "--workers", "2", "--seed", "5", "--out", str(tmp_path)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _terminate_and_check(proc, marker, tmp_path)
    finally:  # whatever failed, leave no process behind
        for pid in _processes_with(marker):
            os.kill(pid, signal.SIGKILL)


def _terminate_and_check(proc, marker, tmp_path):
    deadline = time.monotonic() + 240
    jsonl = None
    while time.monotonic() < deadline:  # until a case has finished and written its line
        found = list(tmp_path.glob("sweep/*/cases.jsonl"))
        if found and found[0].read_text().strip():
            jsonl = found[0]
            break
        time.sleep(0.2)
    assert jsonl is not None, "no case finished"
    assert len(_processes_with(marker)) >= 3  # the sweep and its two workers
    proc.terminate()
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, out
    assert "interrupted after" in out
    time.sleep(1.0)
    assert _processes_with(marker) == []  # no worker outlives it
    finished = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert 1 <= len(finished) < 8 and all("passed" in r for r in finished)
    assert (jsonl.parent / "summary.md").is_file()  # the finished cases are summarised
