"""The experiments are judged as the paper judges them, and no looser: the ramp's error over the
whole trial, the steady-state error beside the paper's, the baselines' crush against the world's
calibration."""

from __future__ import annotations

import numpy as np
import pytest

from control_pc.experiments import metrics as m
from control_pc.experiments.summary import summarise_run, to_markdown


def test_a_ramp_whose_error_peaks_after_the_rice_fails():
    t = np.arange(0.0, 12.0, 1 / 60)
    error = np.where((t > 9.0) & (t < 9.3), 0.3, 0.05)  # the input ends at 8 s; the peak comes after
    during = m.max_abs_between(t, error, 0.0, 8.0)
    to_end = m.max_abs_between(t, error, 0.0, t[-1])
    assert during == pytest.approx(0.05) and to_end == pytest.approx(0.3)
    assert not m.exp1_passed("ramp", True, 0.0, to_end, False, False)
    assert m.exp1_passed("ramp", True, 0.0, 0.24, False, False)
    assert not m.exp1_passed("ramp", True, 0.0, float("nan"), False, False)  # no error measured: fails


def test_the_exp1_criteria_fail_on_each_of_their_conditions():
    assert m.exp1_passed("step", True, 0.5, 9.0, False, False)  # a step's error spikes by design
    assert not m.exp1_passed("step", True, 0.51, 0.0, False, False)
    assert not m.exp1_passed("step", True, float("inf"), 0.0, False, False)
    assert not m.exp1_passed("step", True, 0.1, 0.0, True, False)  # dropped
    assert not m.exp1_passed("ramp", True, 0.0, 0.1, False, True)  # crushed
    assert not m.exp1_passed("step", False, 0.1, 0.0, False, False)  # no grasp
    assert m.exp1_passed("step", True, 0.1, 0.0, None, False) is None  # an outcome not known: not judged
    assert m.exp1_passed("step", True, 0.9, 0.0, None, False) is False  # ... unless a criterion failed
    with pytest.raises(ValueError, match="'pulse'"):
        m.exp1_passed("pulse", True, 0.1, 0.0, False, False)


def test_steady_state_error_against_the_papers():
    assert m.within_paper_steady_state(0.0023) is True
    assert m.within_paper_steady_state(0.0024) is False
    assert m.within_paper_steady_state(float("nan")) is None and m.within_paper_steady_state(None) is None


def test_the_crush_force_is_the_worlds_at_the_crush_else_its_lowest():
    crush = [9.0, 8.0, 6.0, 4.0, 2.0]
    assert m.crush_force_at(crush, [0, 0, 1, 1, 1]) == 6.0
    assert m.crush_force_at(crush, [0, 0, 0, 0, 0]) == 2.0
    assert m.crush_force_at([np.nan, np.nan], [np.nan, np.nan]) is None


def _trial(name, kind, passed, sse, within, err):
    return {"trial": name, "mass_g": 100.0, "input": kind, "passed": passed, "settling_time_s": 0.1,
            "steady_state_error_n_per_s": sse, "steady_state_error_within_paper": within,
            "max_error_to_end_n_per_s": err, "max_error_during_input_n_per_s": err,
            "max_grasp_force_true_n": 3.0, "crush_force_n": 4.2, "dropped": False, "crushed": False}


def test_the_summary_shows_each_trials_steady_state_error_and_the_baselines_against_the_calibration():
    results = [_trial("step-100g-1", "step", True, 0.0011, True, 1.2),
               _trial("step-100g-2", "step", True, 0.0069, False, 1.1),
               {"trial": "baseline-constant-2N-empty", "grasp_force_true_n": 1.83, "crush_force_n": 1.8,
                "crushed": True, "dropped": False}]
    s = summarise_run("exp1", None, results, wall_s=1.0, loop_stats={})
    assert [r["steady_state_error_within_paper"] for r in s["per_trial"]] == [True, False]
    assert s["conditions"][0]["steady_state_error_within_paper"] == 1
    md = to_markdown(s)
    assert "| step-100g-1 | passed | 0.10 | 1.200 | 0.0011 | within (0.5x) |" in md
    assert "| step-100g-2 | passed | 0.10 | 1.100 | 0.0069 | above (3.0x) |" in md
    assert "shows that calibration, not a finding" in md
    assert ("highest Fz 1.83 N against the 1.80 N crush force the world is calibrated to"
            " (crushed, as calibrated)") in md
