"""The rate allowance: under slow loading the hand closes for the shear rate over an adaptive
allowance, so a ramp of load spends the paper's rate budget before it spends grip."""

from __future__ import annotations

import dataclasses
import math

import pytest

from control_pc.controllers.config import (
    ForceFeedbackConfig,
    PIDGains,
    RateAllowanceConfig,
    SlipFloorConfig,
    load_gains,
)
from control_pc.controllers.force_feedback import ForceFeedback
from control_pc.controllers.grip_ceiling import G_M_S2
from control_pc.controllers.rate_allowance import RateAllowance, reduced_request
from microtac_farm.common.errors import ConfigError
from tests.test_grip_ceiling import TAN, _Grasp  # the same wedged cup in a lagging hand

CONFIG = RateAllowanceConfig(target_n_per_s=0.18, on_n_per_s=0.05, fast_n_per_s=1.0, hold_s=1.5,
                             adapt_s=0.5, decay_s=0.3)


def test_the_allowance_adapts_toward_the_target_while_the_load_rises_slowly():
    a = RateAllowance(CONFIG)
    a.update(0.0, 0.10)
    assert a.update(0.25, 0.10) == pytest.approx(0.25 * (0.18 - 0.10) / 0.5)  # (target - rate) / adapt_s
    for i in range(2, 60):
        a.update(i * 0.25, 0.10)
    assert a.allowance_n_per_s == pytest.approx(0.18)  # no further than the target
    for i in range(60, 64):
        a.update(i * 0.25, 0.30)  # a rate over the target gives it back, to no less than 0
    assert a.allowance_n_per_s == pytest.approx(0.0)


def test_a_fast_rate_clears_it_for_the_hold_and_a_stopped_load_lets_it_decay():
    a = RateAllowance(CONFIG)
    for i in range(40):
        a.update(i / 20, 0.10)
    assert a.allowance_n_per_s > 0.1
    assert a.update(2.0, -1.5) == 0.0  # a step (either sign): its settling is judged, not its rate
    assert a.update(3.4, 0.10) == 0.0  # still within hold_s of it
    assert a.update(3.6, 0.10) > 0.0  # after it, slow loading adapts again
    start = a.allowance_n_per_s
    assert a.update(3.9, 0.01) == pytest.approx(start * math.exp(-0.3 / 0.3))  # under on_n_per_s: decays


def test_the_allowance_takes_from_a_closing_request_only():
    assert reduced_request(40.0, 110.0, 0.1) == pytest.approx(29.0)
    assert reduced_request(10.0, 110.0, 0.1) == 0.0  # to no less than zero: it never opens the hand
    assert reduced_request(-25.0, 110.0, 0.1) == -25.0  # an opening request is the PID's


@pytest.mark.parametrize("bad, match", [
    ({"target_n_per_s": 0.0}, "target_n_per_s"),
    ({"on_n_per_s": 0.2}, "on_n_per_s"),
    ({"fast_n_per_s": 0.1}, "fast_n_per_s"),
    ({"adapt_s": 0.0}, "adapt_s"),
    ({"decay_s": -1.0}, "decay_s"),
])
def test_a_bad_allowance_is_refused_by_name(bad, match):
    with pytest.raises(ValueError, match=match):
        RateAllowanceConfig(**bad)


def test_the_gains_file_reads_an_allowance_and_names_a_wrong_key(tmp_path):
    path = tmp_path / "gains.yaml"
    path.write_text("force_feedback:\n  rate_allowance:\n    target_n_per_s: 0.2\n")
    assert load_gains(path).force_feedback.rate_allowance == RateAllowanceConfig(target_n_per_s=0.2)
    path.write_text("force_feedback:\n  rate_allowance:\n    target: 0.2\n")
    with pytest.raises(ConfigError, match="target"):
        load_gains(path)


def _ramp_of_rice(t):  # 250 g poured over 8 s from t = 1 s into the 10 g cup
    return G_M_S2 * (0.01 + 0.25 * min(max((t - 1.0) / 8.0, 0.0), 1.0))


def _run(config, load_of_t, n):
    grasp, ff, fz, rates = _Grasp(load_of_t), ForceFeedback(config), [], []
    for i in range(n):
        out = ff.step(i / 60, grasp.frame(i / 60), grasp.position)
        grasp.move(out.position_ticks)
        fz.append(grasp.fz_n)
        if out.ready and i / 60 > 1.5:
            rates.append(out.delta_fy_n_per_s)
    return fz, rates


FF = ForceFeedbackConfig(pid=PIDGains(kp=110.0, ki=0.05, kd=0.0), window_s=0.25, output_scale=3.0,
                         slip_floor=SlipFloorConfig(friction=0.4, margin=1.25))


def test_a_ramp_under_the_allowance_rises_at_the_target_on_less_grip():
    n = 60 * 11
    pid_fz, pid_rates = _run(FF, _ramp_of_rice, n)
    fz, rates = _run(dataclasses.replace(FF, rate_allowance=CONFIG), _ramp_of_rice, n)
    load_rate = 0.25 * G_M_S2 / 8.0  # 0.31 N/s
    assert max(pid_rates) < 0.6 * load_rate  # the PID alone holds the rate far under the load's...
    assert pid_fz[-1] > 6.0  # ... on 2.7 N of grip per newton of load
    assert max(rates) < 0.25  # the paper's criterion holds under the allowance...
    assert max(rates[60 * 4:60 * 7]) > 0.15  # ... with the rate near the target mid-ramp
    assert fz[-1] < pid_fz[-1] - 2.0  # on 2 N less grip at the end
    # and never under the slip floor's grip for the shear felt (margin 1.25 at a friction of 0.4)
    final_shear = _ramp_of_rice(n / 60) - TAN * fz[-1]
    assert fz[-1] >= 1.25 * final_shear / 0.4 - 0.1


def _step_of_rice(t):  # 300 g over 0.5 s
    return G_M_S2 * (0.01 + 0.3 * min(max((t - 1.0) / 0.5, 0.0), 1.0))


def test_a_step_is_left_to_the_paper_s_pid():
    plain, _ = _run(FF, _step_of_rice, 240)
    allowed, _ = _run(dataclasses.replace(FF, rate_allowance=CONFIG), _step_of_rice, 240)
    assert max(plain) > 5.0
    assert max(abs(a - b) for a, b in zip(plain, allowed)) < 0.1  # the step's fast rate clears it
