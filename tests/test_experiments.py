"""The experiments' metrics, and reduced ``farm run`` runs in lock-step (oracle fingertips: the
world's true forces, SSIM from rendered frames), their run folders, and a run killed part-way."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import types

import numpy as np
import pytest

from control_pc.cli import main
from control_pc.control.loop import LoopConfig
from control_pc.experiments import metrics as m
from control_pc.experiments.recording import COLUMNS, read_ticks
from microtac_farm import FINGERS
from tests.helpers import REPO


def test_settling_time_and_steady_state_error_by_hand():
    t = np.arange(0, 3.0, 0.1)
    e = np.where(t < 1.25, 1.0, 0.01)  # the input ends at 1.0 s; the error falls inside at 1.3 s
    assert m.settling_time_s(t, e, 1.0, 0.05) == pytest.approx(0.3)
    assert m.steady_state_error(t, e, 1.3, 1.0) == pytest.approx(0.01)
    assert m.settling_time_s(t, np.full_like(t, 0.01), 1.0) == 0.0  # never outside
    assert m.settling_time_s(t, np.ones_like(t), 1.0) == float("inf")  # never settles
    assert m.max_abs_between(t, np.sin(t), 0.0, 1.0) == pytest.approx(np.sin(1.0))


def test_stop_time_and_drift_by_hand():
    t = np.arange(0, 2.0, 0.5)
    assert m.stop_time_s(t, [0.1, 0.1, 0.0, 0.0], from_s=0.5) == pytest.approx(0.5)
    assert m.stop_time_s(t, [0.1, 0.1, 0.1, 0.1], from_s=0.5) is None
    assert m.drift_m(np.array([[0, 0, 0], [0.003, 0.004, 0], [0.001, 0, 0]])) == pytest.approx(0.005)
    assert m.mean_abs_error([1.0, 2.0, np.nan], [1.5, 1.0, 3.0]) == pytest.approx(0.75)


def test_slope_is_the_least_squares_rate_and_ignores_gaps():
    t = np.linspace(0.0, 1.0, 61)
    x = 2.0 - 0.3 * t + 0.01 * np.sin(40 * t)
    x[5] = np.nan
    assert m.slope_per_s(t, x) == pytest.approx(-0.3, abs=0.01)
    assert np.isnan(m.slope_per_s([0.0, 0.1], [1.0, 2.0]))  # under three samples


def test_a_trials_snapshot_of_the_tick_log_does_not_grow_while_the_loop_appends(tmp_path):
    # real time: the loop's thread logs a tick between two columns of a trial's metrics; taken from
    # the live list, time_s and true_fy_sum_n came out 478 and 479 long and the run died
    from control_pc.control.loop import TickRecord
    from control_pc.experiments.recording import TickLog

    log = TickLog(tmp_path / "ticks.csv")
    try:
        for i in range(3):
            log(TickRecord(i / 60, "", None, None, None, 0.0))
        snap = log.snapshot()
        log(TickRecord(3 / 60, "", None, None, None, 0.0))
        assert [r["time_s"] for r in snap] == [0.0, 1 / 60, 2 / 60] and len(log.rows) == 4
    finally:
        log.close()


def test_ticks_between_trials_are_in_the_file_and_in_no_trials_rows(tmp_path):
    """The live loop ticks on while a procedure resets the world for its next trial: those ticks
    are written with phase ``reset``, kept out of the next trial's rows (its metrics), and labelled
    with the context set after the world was read, so a reset that lands between a tick's reading
    of the world and its row cannot put the new world under the old trial's name (the embedded
    default's plots showed each trial's hand opening to 0 at its end)."""
    import csv

    from control_pc.control.loop import TickRecord
    from control_pc.experiments.procedures import fresh_world
    from control_pc.experiments.recording import TickLog

    class Experimenter:
        has_truth = True

        def __init__(self):
            self.world = "old"
            self.on_truth = None

        def truth(self):
            if self.on_truth is not None:  # the procedure's thread, while this tick reads the world
                self.on_truth()
                self.on_truth = None
            return {"rice_kg": 0.3 if self.world == "old" else 0.0}

        def reset(self, seed, obj):
            self.world = "new"

    class Loop:
        def set_controller(self, controller):
            pass

    experimenter = Experimenter()
    rig = types.SimpleNamespace(loop=Loop(), experimenter=experimenter)
    log = TickLog(tmp_path / "ticks.csv", experimenter)
    try:
        log.set_context("step-300g-1", "after")
        experimenter.on_truth = None
        log(TickRecord(1.0, "", None, None, None, 0.0))
        # a tick that reads the world, and before its row is written the next trial's reset runs
        experimenter.on_truth = lambda: fresh_world(rig, log, 7, "cup")
        log(TickRecord(1.1, "", None, None, None, 0.0))
        log(TickRecord(1.2, "", None, None, None, 0.0))  # the new world, before the next trial's context
        assert log.snapshot() == []  # the next trial starts with none of them
        log.set_context("step-300g-2", "pregrasp")
        log(TickRecord(1.3, "", None, None, None, 0.0))
        assert [r["trial"] for r in log.snapshot()] == ["step-300g-2"]
    finally:
        log.close()
    with open(tmp_path / "ticks.csv") as fh:
        rows = [(r["trial"], r["phase"], r["true_rice_kg"]) for r in csv.DictReader(fh)]
    # the second tick began under the old trial and read the new world: it is logged as reset
    assert rows == [("step-300g-1", "after", "0.3"), ("", "reset", "0.0"), ("", "reset", "0.0"),
                    ("step-300g-2", "pregrasp", "0.0")]


def test_a_real_time_run_that_reads_late_says_so_in_its_summary(tmp_path):
    # The shipped gains are tuned for readings a frame old; a real-time run on a machine that
    # cannot keep five cameras, the world and the loop going reads them later, and its summary has
    # to say that its trials measured the machine, not only the controller.
    from control_pc.control.loop import TickInputs, TickRecord
    from control_pc.experiments.recording import TickLog
    from control_pc.experiments.summary import summarise_run, timing_warning, to_markdown
    from control_pc.farm.reading import Reading

    def reading(finger, age_s, now_s):
        # captured age_s ago: 1 ms on the node, the rest since it reached the control PC
        return Reading(finger, 0, 0.0, now_s - (age_s - 0.001), 0.001, 0.999, {"fy_n": 0.0})

    log = TickLog(tmp_path / "ticks.csv")
    try:
        for i in range(100):
            now = 10.0 + i / 60
            age = 0.050 if i % 2 else 0.020  # 20 and 50 ms, by turns
            inputs = TickInputs(now, {f: reading(f, age, now) for f in FINGERS}, 7000, None)
            log(TickRecord(now, "", inputs, None, None, 0.0))
        log(TickRecord(12.0, "sensor 'index': newest reading is 120 ms old", None, None, None, 0.0))
        timing = log.timing()
    finally:
        log.close()
    assert timing["ticks"] == 101 and timing["held_ticks"] == 1
    assert timing["age_p50_ms"] == pytest.approx(35.0) and timing["age_p99_ms"] == pytest.approx(50.0)
    assert timing["age_p90_ms"] == pytest.approx(50.0)
    loop = {"ticks": 101, "overruns": 0, "period_target_ms": 1000 / 60, "period_p50_ms": 16.7,
            "period_p99_ms": 30.0, "jitter_p50_ms": 0.5, "jitter_p99_ms": 10.0}
    late = summarise_run("exp3", None, [], 1.0, loop, timing)
    assert "Timing not kept" in late["timing_warning"] and "3.0 frames" in late["timing_warning"]
    assert late["timing_warning"] in to_markdown(late) and "held the hand" in to_markdown(late)
    on_time = dict(timing, age_p50_ms=16.0, age_p99_ms=30.0, held_ticks=0)
    assert timing_warning(loop, on_time) is None
    assert timing_warning(loop, dict(on_time, held_ticks=5)) is not None  # 5 % of ticks held
    assert timing_warning(dict(loop, ticks=0), timing) is None  # lock-step: no loop timer, no warning


def test_backward_rate_is_the_controllers_difference_and_read_over_true_its_gain():
    t = np.arange(30) / 60.0
    x = 0.2 * t + 1.0
    rate = m.backward_rate(t, x, 14)
    assert np.all(np.isnan(rate[:14])) and np.allclose(rate[14:], 0.2)
    x[20] = np.nan
    assert np.isnan(m.backward_rate(t, x, 14)[20]) and np.isnan(m.backward_rate(t, x, 14)[34 - 14])
    with pytest.raises(ValueError, match="window"):
        m.backward_rate(t, x, 0)
    t = np.arange(300) / 60.0  # at rest, a step at 2 s, at rest again
    truth = np.where(t < 2.0, 1.0, 3.0)
    late = np.concatenate([[1.0] * 6, truth[:-6]])  # 6 ticks late: latency does not enter
    assert m.read_over_true(t, truth, 0.6 * late + 0.3, 1.9, t[-1]) == pytest.approx(0.6)
    assert np.isnan(m.read_over_true(t, np.ones(300), truth, 1.9, t[-1]))  # a truth that never moves


def test_backward_rate_differences_the_truth_over_the_controllers_window_in_seconds():
    # In real time the ticks come unevenly: the truth must be differenced as the loop differenced
    # the reading, over its 0.25 s, not over 15 ticks that may span 0.1 s or 0.5 s.
    from control_pc.controllers.grasp_frame import ShearRate

    rng = np.random.default_rng(2)
    t = np.cumsum(rng.choice([0.005, 0.017, 0.045], 400))
    x = np.sin(3.0 * t) + 0.01 * rng.normal(size=t.size)
    loop = ShearRate(15, "difference", 0.25)
    expected = [np.nan if (r := loop.push(ti, 0.0, xi)) is None else r[1] for ti, xi in zip(t, x)]
    got = m.backward_rate(t, x, method="difference", window_s=0.25)
    assert np.array_equal(np.isnan(got), np.isnan(expected))
    assert np.array_equal(got[~np.isnan(got)], np.asarray(expected)[~np.isnan(got)])
    assert not np.allclose(np.nan_to_num(got), np.nan_to_num(m.backward_rate(t, x, 15)))  # 15 ticks differ
    fit = ShearRate(15, "least_squares", 0.25)
    expected = [np.nan if (r := fit.push(ti, 0.0, xi)) is None else r[1] for ti, xi in zip(t, x)]
    got = m.backward_rate(t, x, method="least_squares", window_s=0.25)
    assert np.array_equal(np.isnan(got), np.isnan(expected)) and np.isfinite(got[-1])
    assert np.array_equal(got[~np.isnan(got)], np.asarray(expected)[~np.isnan(got)])
    with pytest.raises(ValueError, match="rate method"):
        m.backward_rate(t, x, 15, "median")
    with pytest.raises(ValueError, match="give one of window"):
        m.backward_rate(t, x, 15, "difference", 0.25)


def test_tail_copies_only_the_newest_rows(tmp_path):
    from control_pc.control.loop import TickRecord
    from control_pc.experiments.recording import TickLog

    log = TickLog(tmp_path / "ticks.csv")
    try:
        for i in range(10):
            log(TickRecord(i / 60, "", None, None, None, 0.0))
        tail = log.tail(3)
        log(TickRecord(10 / 60, "", None, None, None, 0.0))
        assert [r["time_s"] for r in tail] == [7 / 60, 8 / 60, 9 / 60] and log.tail(0) == []
    finally:
        log.close()


def _run(tmp_path, *args) -> tuple[int, object]:
    code = main(["run", *args, "--rig", "lockstep", "--oracle", "--out", str(tmp_path)])
    exp = args[0]
    folder = next((tmp_path / exp).iterdir())
    return code, folder


@pytest.mark.slow
def test_exp1_reduced_run_writes_its_folder(tmp_path):
    code, folder = _run(tmp_path, "exp1", "--trials", "1", "--masses", "100", "--inputs", "step",
                        "--no-baselines")
    for name in ("config.json", "log.txt", "ticks.csv", "trials.jsonl", "summary.json", "summary.md",
                 "exp1_results.png"):
        assert (folder / name).is_file(), name
    ticks = read_ticks(folder / "ticks.csv")
    assert list(ticks.rows[0]) == COLUMNS
    phases = set(ticks.text("phase"))
    assert {"pregrasp", "gentle", "hold", "input", "after"} <= phases
    assert np.nanmax(ticks["true_rice_kg"]) == pytest.approx(0.1, abs=0.002)
    # each fingertip's true forces are logged beside its reading and add up to the summed truth
    held = np.isfinite(ticks["true_fz_sum_n"]) & (ticks["true_fz_sum_n"] > 0.1)
    assert held.sum() > 100
    for axis in ("fy", "fz"):
        total = sum(ticks[f"true_{f}_{axis}_n"] for f in FINGERS)
        assert np.allclose(total[held], ticks[f"true_{axis}_sum_n"][held], atol=1e-9)
    # by default the lock-step rig delivers each reading one tick after its frame (the least a rig
    # can do): the oracle's reading on a tick is the truth of the tick before, 16.7 ms old
    config = json.loads((folder / "config.json").read_text())
    assert config["lockstep_latency_ticks"] == 1
    trial_rows = np.asarray(ticks.text("trial")) == "step-100g-1"
    rows = np.flatnonzero(trial_rows & held)
    rows = rows[rows - 1 >= 0]
    for f in FINGERS:
        assert np.allclose(ticks[f"{f}_fz_n"][rows], ticks[f"true_{f}_fz_n"][rows - 1], atol=1e-9)
        assert np.allclose(ticks[f"{f}_age_ms"][rows], 1000 / 60, atol=1e-6)
    summary = json.loads((folder / "summary.json").read_text())
    (cond,) = summary["conditions"]
    assert cond["mass_g"] == 100 and cond["dropped"] == 0 and cond["crushed"] == 0
    assert summary["paper"]["settling_limit_s"] == 0.5
    trial = json.loads((folder / "trials.jsonl").read_text().splitlines()[0])
    assert trial["grasp_established"] and trial["max_grasp_force_true_n"] < trial["crush_force_n"]
    # the oracle reads the world's shear a tick late, so the criteria on the true shear agree with
    # those on the reading, and it reads all of the shear's change
    assert trial["shear_read_over_true"] == pytest.approx(1.0, abs=0.02)
    assert abs(trial["settling_time_true_s"] - trial["settling_time_s"]) <= 2 / 60 + 1e-9
    assert trial["max_error_during_input_true_n_per_s"] == pytest.approx(
        trial["max_error_during_input_n_per_s"], rel=0.1)
    assert cond["settling_time_true_s"]["n"] == 1
    # judged to the trial's end, and the steady-state error put beside the paper's
    assert trial["max_error_to_end_n_per_s"] >= trial["max_error_during_input_n_per_s"]
    assert trial["steady_state_error_within_paper"] == (trial["steady_state_error_n_per_s"] <= 0.0023)
    assert [r["trial"] for r in summary["per_trial"]] == ["step-100g-1"]
    assert code in (0, 1) and (code == 0) == summary["passed"]


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_exp2_one_pour_neither_drops_nor_crushes_the_cup(tmp_path):
    code, folder = _run(tmp_path, "exp2", "--trials", "1", "--no-baselines")
    trial = json.loads((folder / "trials.jsonl").read_text().splitlines()[0])
    assert trial["grasp_established"] and not trial["dropped"] and not trial["crushed"] and trial["passed"]
    assert trial["poured_out_g"] == pytest.approx(200.0, abs=0.5)  # all of the rice is out
    # the paper: the normal force rises through the rotation, and the grasp slackens again with
    # the cup empty, below the empty cup's crush force and not below the gentle grasp's force
    assert trial["fz_max_during_rotation_n"] > trial["fz_before_rotation_n"] + 0.1
    assert 0.8 * trial["fz_start_n"] < trial["fz_final_n"] < 1.8
    ticks = read_ticks(folder / "ticks.csv")
    phase, tilt, rice = ticks.text("phase"), ticks["true_tilt_deg"], ticks["true_rice_kg"]
    assert {"fill", "rotate", "pour", "return", "after"} <= set(phase)
    # the rice runs out as the cup tilts past its pour angle (an avalanche, a quarter second), so
    # the cup is all but empty by the time it is at 120 deg; the hand never opened past the gentle grasp
    at_120 = np.flatnonzero(tilt > 119.0)[0]
    assert rice[at_120] < 0.005
    # the pair's floor is the hand's (encoder) position on its first full window, which can sit a
    # fraction of a tick under the gentle grasp's last command: that is where the pair starts
    hold = np.isin(phase, ["fill", "rotate", "pour", "return", "after"])
    ready = hold & np.isfinite(ticks["delta_fy_n_per_s"])
    command = ticks["hand_command_ticks"][ready]
    assert command.min() >= ticks["hand_position_ticks"][ready][0] - 1e-6
    assert (code == 0) == json.loads((folder / "summary.json").read_text())["passed"]


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_exp3_leader_reaches_a_short_path(tmp_path):
    code, folder = _run(tmp_path, "exp3", "--path", "[[0,0,0],[60,0,0],[0,0,0]]", "--no-baselines")
    trial = json.loads((folder / "trials.jsonl").read_text().splitlines()[0])
    assert trial["waypoints_reached"] == 2 and trial["leader_released"] and not trial["dropped"]
    assert trial["force_mae_vs_ft_n"]["x"] < 0.2  # the fingertips' shear follows the FT reading
    # the baseline is taken once the grip has settled, so the resting grip is not read as a push:
    # no drift while the leader rests, and the arm stops when the leader lets go
    assert trial["grip_settled_s"] is not None
    assert trial["drift_while_stationary_mm"]["max"] < 2.0
    assert trial["stop_time_after_release_s"] is not None and trial["stop_time_after_release_s"] < 0.5
    assert trial["drift_after_release_mm"] < 1.0
    assert (folder / "exp3_results.png").is_file()


def test_latency_is_a_lockstep_option_only(tmp_path, caplog):
    assert main(["run", "exp1", "--latency-ms", "16.7", "--out", str(tmp_path)]) == 2  # embedded
    assert "--latency-ms" in caplog.text and not any(tmp_path.iterdir())


@pytest.mark.slow
def test_a_run_killed_part_way_keeps_every_tick_written(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "control_pc.cli", "run", "exp1", "--rig", "lockstep",
                             "--oracle", "--trials", "1", "--masses", "100", "--no-baselines",
                             "--out", str(tmp_path)], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        csv_path = None
        while time.monotonic() < deadline:
            found = list(tmp_path.glob("exp1/*/ticks.csv"))
            if found and sum(1 for _ in open(found[0])) > 201:  # the header and 200 ticks
                csv_path = found[0]
                break
            time.sleep(0.2)
        assert csv_path is not None, "the run wrote no ticks"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    ticks = read_ticks(csv_path)
    assert len(ticks) > 200
    complete = [r for r in ticks.rows if r.get("time_s") not in (None, "")]
    assert len(complete) >= len(ticks) - 1  # at most the last line was being written
    assert not (csv_path.parent / "summary.json").exists()  # it was killed before the end


def test_the_embedded_default_slows_world_cameras_and_loop_together_on_a_small_machine(monkeypatch, tmp_path):
    # One core cannot keep five 60 Hz cameras, their models, the world and the loop in real time
    # (two can: docs/performance.md); the embedded default then runs all of them on one slowed
    # clock, and the procedures, the controllers (the loop's clock) and the readings' ages all keep
    # to it.
    import os
    import types

    from control_pc.control.loop import TickInputs, TickRecord
    from control_pc.experiments.rig import LiveExperimentRig
    from control_pc.experiments.runner import _speed
    from control_pc.farm.reading import Reading
    from control_pc.hardware.mock import MockHand
    from microtac_farm.common.errors import ConfigError, StaleReadingError
    from microtac_farm.sim.world.api import WorldAPI

    args = types.SimpleNamespace(rig="embedded", farm=None, speed=None)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0}, raising=False)
    assert _speed(args) == 0.5
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    assert _speed(args) == 1.0
    assert _speed(types.SimpleNamespace(rig="embedded", farm=None, speed=0.25)) == 0.25
    with pytest.raises(ConfigError, match=r"in \(0, 1\]"):
        _speed(types.SimpleNamespace(rig="embedded", farm=None, speed=2.0))
    with pytest.raises(ConfigError, match="real time"):
        _speed(types.SimpleNamespace(rig="embedded", farm="10.0.0.1:9090", speed=0.5))
    assert _speed(types.SimpleNamespace(rig="lockstep", farm=None, speed=None)) == 1.0

    class NoReadings:  # the loop holds the hand on every tick: enough to see its clock
        def latest(self, finger, max_age_s=None):
            raise StaleReadingError(f"sensor '{finger}': none yet")

    records = []
    rig = LiveExperimentRig(NoReadings(), MockHand(WorldAPI()), None, None, LoopConfig(rate_hz=100.0),
                            on_tick=records.append, time_scale=0.5)
    try:
        wall0, sim0 = time.monotonic(), rig.now()
        rig.wait(0.05)  # 50 ms of the rig's time: 100 ms of the wall clock's
        wall1, sim1 = time.monotonic(), rig.now()
    finally:
        rig.close()
    assert sim0 == pytest.approx(0.5 * wall0, abs=0.01) and wall1 - wall0 >= 0.1
    assert sim1 - sim0 == pytest.approx(0.5 * (wall1 - wall0), abs=0.005)
    assert records and all(0.5 * wall0 - 0.01 <= r.time_s <= 0.5 * wall1 + 0.01 for r in records)
    with pytest.raises(ValueError, match="time_scale"):
        LiveExperimentRig(NoReadings(), MockHand(WorldAPI()), None, None, LoopConfig(), time_scale=0.0)

    # a wait asks its condition once a tick, each time after that tick's record is in
    rig = LiveExperimentRig(NoReadings(), MockHand(WorldAPI()), None, None, LoopConfig(rate_hz=50.0),
                            on_tick=records.append, time_scale=1.0)
    asked = []
    try:
        start = len(records)
        assert rig.wait(0.3, until=lambda: asked.append(len(records)) or len(records) - start >= 10)
    finally:
        rig.close()
    assert len(asked) <= 12 and len(set(asked)) == len(asked)  # never twice on the same tick

    # a reading that reached the control PC 20 ms of wall clock before the tick (1 ms on its node)
    # is 10.5 ms old in the experiment's time
    from control_pc.experiments.recording import TickLog

    log = TickLog(tmp_path / "ticks.csv")
    log.time_scale = 0.5
    try:
        wall = 1000.0
        reading = Reading("index", 0, 0.0, wall - 0.020, 0.001, 0.999, {"fy_n": 0.0})
        log(TickRecord(0.5 * wall, "", TickInputs(0.5 * wall, {"index": reading}, 7000, None),
                       None, None, 0.0))
        assert log.rows[0]["index_age_ms"] == pytest.approx(10.5)
        assert log.timing()["time_scale"] == 0.5
    finally:
        log.close()
