"""The simulated world reproduces what the paper reports of the real rig (the physics checks).

Tests step the world in lock-step (simulated time). Where a grasp comes from the gentle-grasp
controller, the fingertips render their frames with the twin and the SSIM comes from those frames;
forces are the world's true contact forces ("oracle" fingertips), so these tests check the plant,
not the model.
"""

from __future__ import annotations

import numpy as np
import pytest

from control_pc.control.adapters import ForceFeedbackStep, GentleGraspStep, HoldStep
from control_pc.control.lockstep import LockstepFingertips, LockstepRig
from control_pc.controllers import ForceFeedback, GentleGrasp, load_gains
from microtac_farm import FINGERS
from microtac_farm.common.errors import ConfigError
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.sim.twin.contact import ContactParams, ContactPose, contact_from_dict, solve_contact
from microtac_farm.sim.world.api import WorldAPI
from microtac_farm.sim.world.params import WorldParams, load_world_params
from microtac_farm.sim.world.world import World

GAINS = load_gains()
# The true forces (oracle) read all of the shear the shipped models read 0.75-0.8 of: they take the
# gains tuned for them (docs/experiments.md), with which the shipped output scale of 3 is too much
ORACLE_GAINS = load_gains(overrides={"force_feedback.output_scale": 2.5, "force_feedback.window_s": 10 / 60,
                                     "force_feedback.pid.kd": 3.0})
SMALL = ProcessingConfig(size=(160, 90), interpolation="area")


def close_to_force(world: World, target_n: float, start_ticks: float = 7100.0) -> float:
    """Close the hand slowly until the summed normal force reaches ``target_n``; returns the position."""
    q = start_ticks
    while world.grasp_force_n() < target_n:
        q += 2.0
        world.command_hand(q)
        world.advance(1 / 60)
        assert q < 9000, "the hand closed without reaching the force"
    world.advance(1.0)
    return q


def gentle_grasp(api: WorldAPI) -> LockstepRig:
    tips = LockstepFingertips(api, oracle=True, processing=SMALL)
    api.command_hand(7050)  # a pre-grasp pose just short of the cup
    api.advance(1.0)
    rig = LockstepRig(api, tips, GentleGraspStep(GentleGrasp(GAINS.gentle, (0, 19000))))
    records = rig.run(15.0, until=lambda r: r.command is not None and r.command.done)
    assert records[-1].command.done, "the gentle grasp was not established in 15 s"
    return rig


@pytest.mark.slow
def test_gentle_grasp_without_control_slips_after_about_20_g_of_rice():
    api = WorldAPI(World(WorldParams()))
    rig = gentle_grasp(api)
    assert 0.2 < api.world.grasp_force_n() < 1.0  # a light grasp
    api.remove_support()
    rig.loop.set_controller(HoldStep())  # no controller: the hand stays where the gentle grasp left it
    rig.fingertips.render = False  # SSIM is not needed any more
    rig.run(1.0)
    assert api.world.slip_onset_kg is None  # the empty cup is held
    api.add_rice(0.06, duration_s=6.0)
    rig.run(6.5)
    assert api.world.slip_onset_kg is not None
    assert 0.010 <= api.world.slip_onset_kg <= 0.035  # the paper: "after approximately 20 g"


def test_constant_grasp_of_about_2_n_deforms_the_empty_cup_but_not_a_full_one():
    empty = World(WorldParams())
    close_to_force(empty, 1.2)
    assert not empty.crushed  # a lighter grasp leaves it whole
    q = empty.hand_command_ticks
    while not empty.crushed and q < 9000:  # close on: the wall gives way at about 2 N
        q += 2.0
        empty.command_hand(q)
        empty.advance(1 / 60)
    assert empty.crushed
    assert 1.5 < empty.max_grasp_force_n < 2.2
    full = World(WorldParams())
    full.add_rice(0.3, duration_s=0.2)
    full.advance(0.5)
    close_to_force(full, 2.0)
    full.advance(2.0)
    assert not full.crushed  # the rice holds the wall out


def _holds(mass_kg: float, hand_ticks: float, max_slip_mm: float = 2.0) -> bool:
    """The cup stays in the grasp and slides less than ``max_slip_mm`` (a loose grasp lets a tapered
    cup slide down until it wedges in; the paper's grasps hold it "without slippage")."""
    w = World(WorldParams())
    w.add_rice(mass_kg, duration_s=0.2)
    w.command_hand(hand_ticks)
    w.advance(1.5)
    w.remove_support()
    w.advance(3.0)
    return not w.dropped and w.slid_mm < max_slip_mm


@pytest.mark.slow
def test_holding_300_g_needs_a_grasp_that_would_crush_the_empty_cup():
    lo, hi = 7200.0, 7700.0  # bisect for the lightest grasp (hand position) that holds 300 g still
    assert not _holds(0.3, lo) and _holds(0.3, hi)
    while hi - lo > 10:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _holds(0.3, mid) else (mid, hi)
    holding = hi
    full = World(WorldParams())
    full.add_rice(0.3, duration_s=0.2)
    full.command_hand(holding)
    full.advance(1.5)
    force = full.grasp_force_n()
    assert force > WorldParams().cup.crush_empty_n
    assert not full.crushed
    empty = World(WorldParams())
    empty.command_hand(holding)
    empty.advance(1.5)
    assert empty.crushed


@pytest.mark.slow
def test_hand_position_settles_later_than_delta_fy_after_a_step():
    api = WorldAPI(World(WorldParams()))
    tips = LockstepFingertips(api, oracle=True, render=False)
    q0 = close_to_force(api.world, 0.5)
    api.remove_support()
    rig = LockstepRig(api, tips, HoldStep(q0))
    rig.run(0.5)
    rig.loop.set_controller(ForceFeedbackStep(ForceFeedback(ORACLE_GAINS.force_feedback, (0, 19000))))
    rig.run(1.0)
    end_of_input = api.world.time_s + 0.5
    api.add_rice(0.2, duration_s=0.5)
    records = rig.run(8.0)
    assert not api.world.dropped and not api.world.crushed
    t = np.array([r.time_s for r in records])
    dfy = np.array([r.command.record["delta_fy_n_per_s"] or 0.0 for r in records])
    q = np.array([r.inputs.hand_position_ticks for r in records], dtype=float)

    def settled_after(x: np.ndarray, band: float) -> float:
        outside = np.flatnonzero(np.abs(x) > band)
        return t[outside[-1]] - end_of_input

    assert dfy.max() > 1.0  # the step was felt
    t_dfy = settled_after(dfy, 0.05)
    t_hand = settled_after(q - q[-1], 3.0)
    assert t_hand > t_dfy + 0.5, (t_dfy, t_hand)


def _bar_world(seed: int = 0) -> World:
    w = World(load_world_params(overrides={"obj": "bar", "seed": seed}))
    close_to_force(w, 4.0)
    w.remove_support()
    w.advance(1.0)
    return w


@pytest.mark.parametrize("axis", [0, 1])
def test_a_leaders_push_moves_the_ft_reading_and_the_fingertip_shear_the_same_way(axis):
    w = _bar_world()
    before = np.array([sum(w.contact(f).forces_n[axis] for f in FINGERS)])
    w.leader_force_n = 2.0 * w.grasp_axes()[axis]  # 2 N along x' (or y'), in the base frame
    w.leader_active = False  # held by hand here rather than by the waypoint script
    w._step_leader = lambda h: None  # noqa: SLF001 - keep the force constant for this check
    w.advance(0.5)
    ft = w.ft_reading_n()
    after = np.array([sum(w.contact(f).forces_n[axis] for f in FINGERS)])
    assert ft[axis] == pytest.approx(2.0, abs=0.1)
    assert after[0] - before[0] == pytest.approx(2.0, abs=0.2)  # the fingertips take the push


def test_contacts_are_the_twins_solved_contacts():
    w = World(WorldParams())
    close_to_force(w, 1.0)
    w.remove_support()
    w.add_rice(0.05, duration_s=0.3)
    w.advance(1.0)
    api = WorldAPI(w)
    for i, f in enumerate(FINGERS):
        c = w.contact(f)
        assert c.fz_n == pytest.approx(w.fz_n[i], rel=1e-9, abs=1e-12)
        assert np.hypot(c.fx_n, c.fy_n) == pytest.approx(np.hypot(*w.shear_force_n[i]), rel=1e-9, abs=1e-12)
        again = solve_contact(ContactPose(c.pose.z_mm, c.pose.alpha_deg, c.pose.beta_deg, c.pose.x_mm,
                                          c.pose.y_mm), ContactParams(friction_coefficient=w.friction))
        assert again.fx_n == pytest.approx(c.fx_n) and again.fz_n == pytest.approx(c.fz_n)
        # what a remote fingertip rebuilds from the service's plain dict is the same contact, bit for bit
        rebuilt = contact_from_dict(api.contact_state(f))
        assert (rebuilt.fx_n, rebuilt.fy_n, rebuilt.fz_n, rebuilt.pose) == (c.fx_n, c.fy_n, c.fz_n, c.pose)
        assert np.array_equal(rebuilt.rotation, c.rotation)
        assert np.array_equal(rebuilt.elastic_shear_mm, c.elastic_shear_mm)
    total_fy = sum(w.contact(f).fy_n for f in FINGERS)
    # at rest the shear carries the weight, less what the squeeze on the wedge carries
    cone = w.grasp_force_n() * np.tan(np.radians(w.params.cup.wedge_angle_deg))
    assert total_fy == pytest.approx(w.load_n[1] - cone, rel=0.05)


@pytest.mark.slow
def test_rice_pours_out_past_the_pour_angle_and_its_centre_of_mass_moves():
    from scipy.spatial.transform import Rotation

    w = World(WorldParams())
    w.add_rice(0.3, duration_s=0.2)
    w.command_hand(7500)
    w.advance(1.5)
    w.remove_support()
    w.advance(0.5)
    filled = w.rice_kg
    assert filled == pytest.approx(0.3, abs=0.002)
    upright = w.arm.rotation
    tilted = upright * Rotation.from_euler("z", -120, degrees=True)
    w.command_arm_pose(w.arm.position_m, tilted, angular_speed_rad_s=0.5)
    com_x = []
    for _ in range(12):
        w.advance(0.5)
        com_x.append(abs(w.com_mm[0]))
    assert w.tilt_deg() == pytest.approx(120, abs=1.0)
    assert w.poured_out_kg > 0.2  # most of the rice is out
    assert max(com_x) > 5.0  # the rice ran to the lip
    assert w.poured_out_kg + w.rice_kg == pytest.approx(filled, abs=1e-9)
    # a constant grasp does not follow the rice out: the emptied cup is crushed (why exp 2 needs control)
    assert w.crushed


def test_arm_speed_command_lapses_and_pose_moves_arrive():
    from scipy.spatial.transform import Rotation

    w = World(WorldParams())
    start = w.arm.position_m.copy()
    w.command_arm_velocity([0.1, 0, 0, 0, 0, 0], acceleration=1.0)
    w.advance(0.05)
    assert w.arm.velocity[0] > 0
    w.advance(1.0)  # no renewal: the command lapses after 0.1 s and the arm brakes
    assert abs(w.arm.velocity[0]) < 1e-9
    assert 0.0 < w.arm.position_m[0] - start[0] < 0.05
    target = start + np.array([0.0, 0.05, 0.0])
    w.command_arm_pose(target, Rotation.from_euler("xyz", [90, 0, 0], degrees=True), speed_m_s=0.1)
    w.advance(2.0)
    assert np.allclose(w.arm.position_m, target, atol=1e-6) and not w.arm_moving()
    w.command_arm_velocity([5.0, 0, 0, 0, 0, 0])  # clamped to the arm's limit
    assert np.linalg.norm(w.arm.velocity_command[:3]) == pytest.approx(WorldParams().arm.max_speed_m_s)


@pytest.mark.slow
def test_deterministic_under_a_seed():
    def run(seed):
        w = _bar_world(seed)
        w.start_leader()
        w.advance(2.0)
        return np.array([*w.leader_force_n, *w.ft_reading_n(), w.grasp_force_n()])

    assert np.array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_world_config_errors_name_the_key(tmp_path):
    bad = tmp_path / "world.yaml"
    bad.write_text("cup: {frition: 0.5}\n")
    with pytest.raises(ConfigError, match="frition"):
        load_world_params(bad)
    bad.write_text("cup: {friction: -1}\n")
    with pytest.raises(ConfigError, match="friction"):
        load_world_params(bad)
