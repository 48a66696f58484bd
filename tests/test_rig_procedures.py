"""The real rig's procedures: the person at the console judges each trial, a trial whose outcome is
not known is not judged (never passed), and experiment 3 senses the leader's release."""

from __future__ import annotations

import io
import json
import os
import termios
import threading

import numpy as np
import pytest

from control_pc.experiments import metrics as m
from control_pc.experiments import runner
from control_pc.experiments.rig import ConsoleExperimenter
from control_pc.experiments.summary import summarise_run, to_markdown
from microtac_farm.sim.world.experimenter import WorldExperimenter


# -- the console ----------------------------------------------------------------------------------
def test_the_console_asks_and_reads_scripted_answers():
    out = io.StringIO()
    con = ConsoleExperimenter(io.StringIO("\n\nx\nd\n\nn\ny\n"), out)
    con.reset(0, "cup")  # Enter
    con.add_rice(0.1, 0.8)  # Enter
    # a key that is not an answer is asked again; d: dropped, not crushed
    assert con.judge("step-100g-1", "cup") == {"dropped": True, "crushed": False}
    assert "'x' is not one of d/c/b/n" in out.getvalue()
    assert "pour 100 g of rice into the cup in one go" in out.getvalue()
    con.start_leader()
    assert con.judge("lead-1", "bar") == {"dropped": False, "followed_path": True}
    assert not con.at_end


@pytest.mark.parametrize("key, expected", [("c", (False, True)), ("b", (True, True)), ("N", (False, False))])
def test_each_cup_key_says_what_became_of_the_cup(key, expected):
    got = ConsoleExperimenter(io.StringIO(f"{key}\n"), io.StringIO()).judge("t", "cup")
    assert (got["dropped"], got["crushed"]) == expected


def test_at_the_end_of_the_input_nothing_blocks_and_nothing_is_judged():
    con = ConsoleExperimenter(io.StringIO("\n"), io.StringIO())
    con.reset(0, "cup")  # the one line there is
    con.add_rice(0.1, 8.0)  # the input has ended: skipped, no error
    assert con.at_end
    assert con.judge("ramp-100g-1", "cup") == {"dropped": None, "crushed": None}
    assert con.judge("lead-1", "bar") == {"dropped": None, "followed_path": None}
    # and with no input at all (no one at the console: stdin is /dev/null)
    with open(os.devnull) as null:
        got = ConsoleExperimenter(null, io.StringIO()).judge("t", "cup")
    assert got == {"dropped": None, "crushed": None}


def test_answers_that_never_come_right_are_not_a_judgement():
    con = ConsoleExperimenter(io.StringIO("x\ny\nz\n"), io.StringIO(), max_tries=3)
    assert con.judge("t", "cup") == {"dropped": None, "crushed": None}


class Screen(io.StringIO):
    """The console's output; ``asked`` is set when a question is on it."""

    def __init__(self):
        super().__init__()
        self.asked = threading.Event()

    def write(self, text):
        if text.lstrip().startswith("???"):
            self.asked.set()
        return super().write(text)


def test_on_a_terminal_one_keypress_answers():
    master, slave = os.openpty()
    try:
        with open(slave, closefd=False) as tty_in:
            def press(key: bytes):  # as a person does: once the question is on the screen
                assert screen.asked.wait(10)
                screen.asked.clear()
                os.write(master, key)

            screen = Screen()
            con = ConsoleExperimenter(tty_in, screen)
            presser = threading.Thread(target=press, args=(b"c",))
            presser.start()
            assert con.judge("t", "cup") == {"dropped": False, "crushed": True}  # no Enter needed
            presser.join()
            presser = threading.Thread(target=press, args=(b"\x04",))  # Ctrl-D: no one will answer
            presser.start()
            assert con.judge("t", "cup") == {"dropped": None, "crushed": None} and con.at_end
            presser.join()
            assert termios_lflag(slave) & termios.ICANON  # the terminal's line mode is restored
    finally:
        os.close(master)
        os.close(slave)


def termios_lflag(fd: int) -> int:
    return termios.tcgetattr(fd)[3]


# -- verdicts and the summary ---------------------------------------------------------------------
def test_an_unknown_criterion_never_passes_a_trial():
    assert m.verdict(True, True) is True
    assert m.verdict(True, None) is None
    assert m.verdict(False, None) is False  # a criterion that failed fails it, known or not the rest
    assert m.not_any(False, False) is True and m.not_any(None, False) is None
    assert m.not_any(None, True) is False


def _exp2_results(passed):
    return [{"trial": f"pour-{i + 1}", "gravity_scaling": True, "passed": p,
             "dropped": None if p is None else not p, "crushed": None if p is None else False,
             "fz_before_rotation_n": 1.0, "fz_max_during_rotation_n": 1.5, "poured_out_g": 200.0}
            for i, p in enumerate(passed)]


def test_a_run_with_an_unjudged_trial_does_not_pass_and_says_so():
    s = summarise_run("exp2", None, _exp2_results([True, None]), wall_s=1.0, loop_stats={})
    assert (s["passed"], s["passed_trials"], s["failed_trials"], s["not_judged_trials"]) == (False, 1, 0, 1)
    assert s["dropped_unknown"] == 1 and s["dropped"] == 0
    md = to_markdown(s)
    assert md.startswith("# exp2: 1/2 trials passed, 1 not judged") and "Dropped 0 (1 not known)" in md
    assert runner.exit_status(s) == runner.EXIT_NOT_JUDGED == 3
    failed = summarise_run("exp2", None, _exp2_results([False, None]), wall_s=1.0, loop_stats={})
    assert runner.exit_status(failed) == runner.EXIT_FAILED
    ok = summarise_run("exp2", None, _exp2_results([True, True]), wall_s=1.0, loop_stats={})
    assert runner.exit_status(ok) == runner.EXIT_PASSED


# -- experiment 3's release, from the sensed forces -----------------------------------------------
def test_a_rest_at_a_waypoint_is_not_a_release_and_letting_go_is():
    d = m.ReleaseDetector(0.2, quiet_s=3.0, engage_s=0.2)
    t = np.arange(0, 20, 1 / 60)
    push = np.where((t > 1) & (t < 5), 2.0, 0.05)  # push 4 s
    push = np.where((t >= 5) & (t < 6.5), 0.03, push)  # rest 1.5 s at the waypoint
    push = np.where((t >= 6.5) & (t < 10), -1.5, push)  # push back
    released = None
    for ti, f in zip(t, push):  # from 10 s: let go
        released = d.update(ti, [f, 0.0, 0.0]) or released
        if ti < 12.9:
            assert released is None, ti
    assert released == pytest.approx(10.0, abs=1 / 60)
    # a reading missing (nan) breaks the quiet stretch
    d = m.ReleaseDetector(0.2, quiet_s=1.0)
    for ti in np.arange(0, 0.5, 0.1):
        d.update(ti, [1.0, 0, 0])
    for ti in np.arange(0.5, 1.2, 0.1):
        d.update(ti, [0.0, 0, 0])
    d.update(1.2, [np.nan, 0, 0])
    assert d.update(1.4, [0.0, 0, 0]) is None and d.update(2.45, [0, 0, 0]) == pytest.approx(1.4)


def test_quiet_stretches_and_speed_from_positions_by_hand():
    t = np.arange(10) * 0.5
    f = np.array([1, 0, 0, 0, 1, 0, 0, 0, 0, 0], float)[:, None] * [1, 0, 0]
    assert m.quiet_stretches(t, f, 0.2, 1.0) == [(0.5, 1.5), (2.5, 4.5)]
    pos = np.zeros((4, 3))
    pos[:, 0] = [0, 0.01, 0.03, 0.03]
    assert np.allclose(m.speed_from_positions([0, 1, 2, 3], pos), [np.nan, 0.01, 0.02, 0.0], equal_nan=True)


# -- whole trials on the simulated world, judged as on the real rig -------------------------------
class OperatorOnTheWorld(WorldExperimenter):
    """The simulated world does what a person would, but the run sees none of its truth (as on the
    real rig: no true forces in the tick log, no ``leader_released_s``); a person at the console
    (scripted stdin) judges each trial."""

    has_truth = False

    def __init__(self, api, stdin):
        super().__init__(api)
        self.console = ConsoleExperimenter(stdin, io.StringIO())

    def judge(self, trial, obj):
        return self.console.judge(trial, obj)

    def truth(self):
        return {}


def _run_judged_by(monkeypatch, tmp_path, answers: str, *args):
    real = runner.build_rig

    def build(a, folder, ticklog, *more):
        rig, owner = real(a, folder, ticklog, *more)
        operator = OperatorOnTheWorld(rig.experimenter.api, io.StringIO(answers))
        rig.experimenter = ticklog.experimenter = operator
        return rig, owner

    monkeypatch.setattr(runner, "build_rig", build)
    code = runner.run_experiment(runner_args(*args, "--rig", "lockstep", "--oracle", "--no-baselines",
                                             "--out", str(tmp_path)))
    folder = next((tmp_path / args[0]).iterdir())
    trials = [json.loads(line) for line in (folder / "trials.jsonl").read_text().splitlines()]
    summary = json.loads((folder / "summary.json").read_text())
    return code, trials, summary, (folder / "summary.md").read_text()


def runner_args(*argv):
    from control_pc.cli import build_parser

    return build_parser().parse_args(["run", *argv])


@pytest.mark.slow
def test_an_exp1_trial_no_one_judged_is_not_judged_and_the_run_exits_3(monkeypatch, tmp_path, capsys):
    code, (trial,), summary, md = _run_judged_by(monkeypatch, tmp_path, "", "exp1", "--trials", "1",
                                                 "--masses", "100", "--inputs", "step")
    assert trial["dropped"] is None and trial["crushed"] is None and trial["judged_by"] is None
    assert trial["max_grasp_force_true_n"] is None  # the run saw none of the world's truth
    assert trial["passed"] is None
    assert summary["not_judged_trials"] == 1 and summary["passed_trials"] == 0 and not summary["passed"]
    assert "1 not judged" in md and code == runner.EXIT_NOT_JUDGED
    assert "dropped=not known" in capsys.readouterr().out


@pytest.mark.slow
def test_exp1_takes_the_operators_word(monkeypatch, tmp_path):
    # the cup held (the world says so too), but the operator says it dropped: the trial fails
    code, (trial,), summary, _md = _run_judged_by(monkeypatch, tmp_path, "d\n", "exp1",
                                                  "--trials", "1", "--masses", "100", "--inputs", "step")
    assert trial["judged_by"] == "operator" and trial["dropped"] is True and trial["passed"] is False
    assert summary["failed_trials"] == 1 and code == runner.EXIT_FAILED


@pytest.mark.slow
def test_exp3_senses_the_release_without_the_worlds_truth(monkeypatch, tmp_path):
    code, (trial,), summary, _md = _run_judged_by(monkeypatch, tmp_path, "n\ny\n", "exp3",
                                                  "--path", "[[0,0,0],[60,0,0],[0,0,0]]")
    assert trial["leader_released"] and trial["release_sensed_s"] is not None
    assert trial["waypoints_reached"] is None and trial["followed_path"] is True and trial["dropped"] is False
    # stationary: wherever the sensed force was under the dead-band before the release
    assert trial["drift_while_unforced_mm"]["n"] >= 1 and trial["drift_while_unforced_mm"]["max"] < 2.0
    assert trial["stop_time_after_release_s"] is not None and trial["stop_time_after_release_s"] < 0.5
    assert trial["passed"] is True and code == runner.EXIT_PASSED and summary["passed"]


@pytest.mark.slow
def test_exp2_on_the_rig_reads_the_normal_force_from_the_fingertips(monkeypatch, tmp_path):
    code, (trial,), summary, md = _run_judged_by(monkeypatch, tmp_path, "n\n", "exp2", "--trials", "1")
    assert trial["judged_by"] == "operator" and trial["dropped"] is False and trial["crushed"] is False
    assert trial["normal_force_from"] == "fz_sum_n" and trial["poured_out_g"] is None
    # the paper: the normal force the fingertips read rises through the rotation
    assert trial["fz_max_during_rotation_n"] > trial["fz_before_rotation_n"]
    assert trial["passed"] is True and code == runner.EXIT_PASSED and "Dropped 0, crushed 0 of 1" in md


class WorldOnItsOwnClock(WorldExperimenter):
    """The world's truth stamped 1000 s from the loop's clock, as the embedded default's world service
    stamps it (its clock starts with it; the loop's is the control PC's monotonic clock)."""

    def truth(self):
        out = dict(self.api.truth())
        out["time_s"] += 1000.0
        out["leader_reached"] = [[i, t + 1000.0] for i, t in out.get("leader_reached") or []]
        if out.get("leader_released_s") is not None:
            out["leader_released_s"] += 1000.0
        return out


@pytest.mark.slow
def test_exp3_judges_the_worlds_times_on_the_loops_clock(monkeypatch, tmp_path):
    real = runner.build_rig

    def build(a, folder, ticklog, *more):
        rig, owner = real(a, folder, ticklog, *more)
        rig.experimenter = ticklog.experimenter = WorldOnItsOwnClock(rig.experimenter.api)
        return rig, owner

    monkeypatch.setattr(runner, "build_rig", build)
    args = runner_args("exp3", "--path", "[[0,0,0],[60,0,0],[0,0,0]]", "--rig", "lockstep", "--oracle",
                       "--no-baselines", "--out", str(tmp_path))
    code = runner.run_experiment(args)
    folder = next((tmp_path / "exp3").iterdir())
    (trial,) = [json.loads(line) for line in (folder / "trials.jsonl").read_text().splitlines()]
    # the leader's dwells are found in the ticks (before: looked for 1000 s away, none, not judged)
    assert trial["drift_while_stationary_mm"]["n"] >= 1 and trial["drift_while_stationary_mm"]["max"] < 2.0
    assert abs(trial["true_release_s"] - trial["release_sensed_s"]) < 5.0
    assert trial["passed"] is True and code == runner.EXIT_PASSED
