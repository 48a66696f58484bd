"""The grip ceiling: a bound on the grasp's normal force from the object's calibrated crush line."""

from __future__ import annotations

import dataclasses
import math

import pytest

from control_pc.controllers.config import (
    ForceFeedbackConfig,
    GravityScaledConfig,
    GripCeilingConfig,
    PIDGains,
    SlipFloorConfig,
    load_gains,
)
from control_pc.controllers.force_feedback import ForceFeedback
from control_pc.controllers.grasp_frame import GraspFrame
from control_pc.controllers.gravity import upright_rotation
from control_pc.controllers.gravity_scaled import GravityScaledPair
from control_pc.controllers.grip_ceiling import (
    G_M_S2,
    GripCeiling,
    ceiling_n,
    load_n,
    opening_limit_ticks_per_s,
    slip_floor_n,
)
from microtac_farm.common.errors import ConfigError

CUP = GripCeilingConfig(fraction=0.7)
TAN = math.tan(math.radians(CUP.wedge_deg))


def test_the_ceiling_follows_the_crush_line_through_the_fill_the_load_says():
    empty_load = CUP.object_mass_kg * G_M_S2
    assert ceiling_n(CUP, empty_load) == pytest.approx(CUP.fraction * CUP.crush_empty_n)
    full_load = (CUP.object_mass_kg + CUP.capacity_kg) * G_M_S2
    assert ceiling_n(CUP, full_load) == pytest.approx(CUP.fraction * CUP.crush_full_n)
    assert ceiling_n(CUP, 5 * full_load) == pytest.approx(CUP.fraction * CUP.crush_full_n)  # overfull
    half = (CUP.object_mass_kg + CUP.capacity_kg / 2) * G_M_S2
    mid_n = (CUP.crush_empty_n + CUP.crush_full_n) / 2
    assert ceiling_n(CUP, half) == pytest.approx(CUP.fraction * mid_n)
    # the load: upright, the shear along y and the wedge's share of the normal force; a wedge that
    # more than carries the empty cup (the shear pointing up) is not more load
    assert load_n(CUP, 0.3, 1.0, 4.0) == pytest.approx(1.0 + 4.0 * TAN)
    assert load_n(CUP, 0.0, -0.43, 2.5) == pytest.approx(2.5 * TAN - 0.43)
    assert load_n(CUP, 0.0, -2.0, 1.0) == 0.0
    # on its side (gravity along x) the shear along x carries it all and the wedge's axis is level
    assert load_n(CUP, 1.2, 0.4, 4.0, g_x=1.0, g_y=0.0) == pytest.approx(1.2)
    # under the ceiling the command may close in proportion to the margin, above it must open
    c, limit = ceiling_n(CUP, 2.0), GripCeiling(CUP).closing_limit_ticks_per_s
    assert limit(0.0, 2.0, 3.0, None) == pytest.approx(CUP.gain_ticks_per_s_per_n * (c - 3.0))
    assert limit(0.0, 0.5, 6.0, None) < 0 < limit(0.0, 3.0, 2.0, None)


def test_a_fast_shear_rate_lowers_the_share_for_the_hold_that_follows():
    config = GripCeilingConfig(fraction=0.9, fast_fraction=0.6, fast_rate_n_per_s=1.0, fast_hold_s=1.5)
    ceiling = GripCeiling(config)
    assert ceiling.fraction(0.0, 0.5) == 0.9  # a ramp's rate: the full share
    assert ceiling.fraction(1.0, -1.2) == 0.6  # a step's (either sign): the lower one
    assert ceiling.fraction(2.5, 0.0) == 0.6  # ... held 1.5 s after the last fast tick
    assert ceiling.fraction(2.51, None) == 0.9  # ... and no longer
    ceiling.fraction(3.0, 2.0)
    ceiling.reset()
    assert ceiling.fraction(3.1, 0.0) == 0.9  # a new grasp starts from the full share


@pytest.mark.parametrize("bad, match", [
    ({"fraction": 0.0}, "fraction"), ({"fraction": 1.2}, "fraction"),
    ({"fast_fraction": 0.0}, "fast_fraction"),
    ({"fast_rate_n_per_s": 0.0}, "fast_rate_n_per_s"), ({"fast_hold_s": -1.0}, "fast_hold_s"),
    ({"crush_full_n": 1.0}, "crush_full_n"), ({"wedge_deg": 90.0}, "wedge_deg"),
    ({"capacity_kg": 0.0}, "capacity_kg"), ({"gain_ticks_per_s_per_n": -1.0}, "gain_ticks_per_s_per_n")])
def test_a_bad_calibration_is_refused_by_name(bad, match):
    with pytest.raises(ValueError, match=match):
        GripCeilingConfig(**bad)


def test_the_gains_file_reads_a_ceiling_and_names_a_wrong_key(tmp_path):
    path = tmp_path / "gains.yaml"
    path.write_text("force_feedback:\n  grip_ceiling:\n    fraction: 0.6\n")
    assert load_gains(path).force_feedback.grip_ceiling == GripCeilingConfig(fraction=0.6)
    path.write_text("force_feedback:\n  grip_ceiling:\n    fracton: 0.6\n")
    with pytest.raises(ConfigError, match="did you mean 'fraction'"):
        load_gains(path)


class _Grasp:
    """A hand squeezing a wedged cup: its motor follows the command with a 60 ms lag, the grasp
    gains 0.025 N of normal force a tick past contact, and the shear is the load less tan(wedge) of
    the normal force (docs/world.md)."""

    STIFFNESS_N_PER_TICK, LAG = 0.025, 1 - math.exp(-(1 / 60) / 0.06)

    def __init__(self, load_of_t):
        self.load_of_t, self.position, self.fz_n = load_of_t, 7220.0, 0.0  # a gentle 0.5 N
        self.move(self.position)

    def frame(self, t):
        return GraspFrame(0.0, self.load_of_t(t) - TAN * self.fz_n, self.fz_n)

    def move(self, command_ticks):
        self.position += self.LAG * (command_ticks - self.position)
        self.fz_n = self.STIFFNESS_N_PER_TICK * max(self.position - 7200.0, 0.0)


def _step_of_rice(t):  # a 300 g step of rice into the 10 g cup over 0.5 s
    return G_M_S2 * (0.01 + 0.3 * min(max((t - 1.0) / 0.5, 0.0), 1.0))


def _grasp(controller, n=300, dt=1 / 60, step=None):
    grasp, fz, ceilings = _Grasp(_step_of_rice), [], []
    for i in range(n):
        frame = grasp.frame(i * dt)
        out = (controller.step(i * dt, frame, grasp.position) if step is None
               else step(controller, i * dt, frame, grasp.position))
        grasp.move(out.position_ticks)
        fz.append(grasp.fz_n)
        ceilings.append(ceiling_n(CUP, load_n(CUP, frame.fx_n, frame.fy_n, frame.fz_n)))
    return fz, ceilings


FF = ForceFeedbackConfig(pid=PIDGains(kp=110.0, ki=0.05, kd=0.0), window_s=0.25, output_scale=6.0)


def test_force_feedback_under_a_ceiling_keeps_the_normal_force_under_it():
    free, _ = _grasp(ForceFeedback(FF))
    capped, ceilings = _grasp(ForceFeedback(dataclasses.replace(FF, grip_ceiling=CUP)))
    full_ceiling = CUP.fraction * CUP.crush_full_n
    assert max(free) > full_ceiling + 1.0  # the PID alone squeezes past 0.7 of the full cup's crush force
    assert max(capped) < full_ceiling + 0.25  # the ceiling holds it there, less the motor lag's overshoot
    assert all(f <= c + 0.25 for f, c in zip(capped, ceilings))  # ... at every fill on the way
    # and it still grips: the load needs W / (mu + tan(wedge)) = 3.7 N at a friction of 0.6
    assert capped[-1] > 0.9 * full_ceiling


def test_the_pair_under_a_ceiling_keeps_the_normal_force_under_it():
    pair = GravityScaledConfig(pid_x=PIDGains(kp=110.0, ki=0.05, kd=0.0),
                               pid_y=PIDGains(kp=110.0, ki=0.05, kd=0.0), window_s=0.25,
                               output_scale=6.0, output_scale_x=6.0)
    upright = upright_rotation()
    run = lambda c, t, frame, pos: c.step(t, frame, upright, pos)  # noqa: E731
    free, _ = _grasp(GravityScaledPair(pair), step=run)
    capped, _ = _grasp(GravityScaledPair(dataclasses.replace(pair, grip_ceiling=CUP)), step=run)
    assert max(free) > CUP.fraction * CUP.crush_full_n + 1.0
    assert max(capped) < CUP.fraction * CUP.crush_full_n + 0.25


def test_the_slip_floor_holds_the_shear_felt_at_the_lowest_friction():
    floor = SlipFloorConfig(friction=0.4, margin=1.25)
    assert slip_floor_n(floor, 0.3, -0.4) == pytest.approx(1.25 * 0.5 / 0.4)  # any direction of shear
    assert opening_limit_ticks_per_s(floor, 0.0, 1.0, 5.0) == pytest.approx(500.0 * (3.125 - 5.0))
    assert opening_limit_ticks_per_s(floor, 0.0, 1.0, 2.0) > 0  # under the floor: close
    with pytest.raises(ValueError, match="margin"):
        SlipFloorConfig(margin=0.9)
    with pytest.raises(ValueError, match="friction"):
        SlipFloorConfig(friction=0.0)


def _rice_poured_out(t):  # 300 g in the cup, 200 g of it poured out over 1 s
    return G_M_S2 * (0.31 - 0.2 * min(max((t - 1.0) / 1.0, 0.0), 1.0))


def test_force_feedback_over_a_slip_floor_gives_back_no_grip_the_shear_still_needs():
    floor = SlipFloorConfig(friction=0.4, margin=1.25)

    def run(config):
        grasp, fz, floors = _Grasp(_rice_poured_out), [], []
        grasp.position = 7200.0 + 6.5 / grasp.STIFFNESS_N_PER_TICK  # the full cup's grip
        grasp.move(grasp.position)
        ff = ForceFeedback(config)
        for i in range(240):
            frame = grasp.frame(i / 60)
            grasp.move(ff.step(i / 60, frame, grasp.position).position_ticks)
            fz.append(grasp.fz_n)
            floors.append(slip_floor_n(floor, frame.fx_n, frame.fy_n))
        return fz, floors

    free, floors = run(FF)
    assert free[-1] < floors[-1] - 1.0  # the PID gives back the grip as the shear goes, past the floor
    held, floors = run(dataclasses.replace(FF, slip_floor=floor))
    assert held[-1] > floors[-1] - 0.25 and held[-1] > free[-1] + 1.0
