"""The controllers (control_pc/controllers): pure logic, checked against hand-computed numbers."""

from __future__ import annotations

import dataclasses
import doctest
import importlib
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from control_pc.controllers import (
    APPROACH,
    CONTACT,
    ESTABLISHED,
    PID,
    ControlGains,
    ForceFeedback,
    ForceFeedbackConfig,
    GentleGrasp,
    GentleGraspConfig,
    GraspFrame,
    GravityScaledConfig,
    GravityScaledPair,
    GripCeilingConfig,
    LeaderFollower,
    LeaderFollowerConfig,
    PIDGains,
    RateAllowanceConfig,
    ShearRate,
    SlipFloorConfig,
    default_gains_path,
    gravity_angles,
    load_gains,
    rotate_about_grasp_z,
    rotation_from_rotvec,
    rotation_from_ur_pose,
    scale,
    upright_rotation,
    velocity_to_base,
)
from control_pc.controllers.gravity import as_rotation
from microtac_farm.common.errors import ConfigError

DEG = math.pi / 180


def degrees(pair):
    return tuple(float(np.degrees(v)) for v in pair)


# -- PID ---------------------------------------------------------------------------------------------


def test_pid_pure_proportional():
    pid = PID(kp=2.0)
    assert pid.step(3.0, dt=0.1) == 6.0  # 2 * 3
    assert pid.step(-1.5, dt=0.1) == -3.0  # 2 * -1.5, no memory


def test_pid_integral_accumulates_error_times_dt():
    pid = PID(kp=0.0, ki=0.5)
    # I = 1*0.1 = 0.1 -> 0.05; I = 0.1 + 2*0.2 = 0.5 -> 0.25; I = 0.5 - 1*0.1 = 0.4 -> 0.2
    outputs = [pid.step(e, dt) for e, dt in [(1.0, 0.1), (2.0, 0.2), (-1.0, 0.1)]]
    assert outputs == pytest.approx([0.05, 0.25, 0.2])
    assert pid.integral == pytest.approx(0.4)


def test_pid_derivative_unfiltered_and_no_kick_on_first_step():
    pid = PID(kp=0.0, kd=0.5)
    assert pid.step(5.0, dt=0.01) == 0.0  # first step: no previous error, no kick
    assert pid.step(6.0, dt=0.01) == pytest.approx(50.0)  # 0.5 * (6 - 5) / 0.01
    assert pid.step(6.0, dt=0.01) == pytest.approx(0.0)  # constant error: no derivative


def test_pid_derivative_of_another_signal_than_the_error():
    """``derivative_of``: the derivative term differentiates that signal; P and I keep the error."""
    pid = PID(kp=1.0, ki=0.0, kd=2.0)
    assert pid.step(5.0, dt=0.1, derivative_of=1.0) == pytest.approx(5.0)  # first step: no kick
    # the error holds at 5 (its own derivative would be 0); the other signal rises by 0.5
    assert pid.step(5.0, dt=0.1, derivative_of=1.5) == pytest.approx(5.0 + 2.0 * 0.5 / 0.1)
    assert pid.d_term == pytest.approx(10.0)
    with pytest.raises(ValueError, match="derivative input"):
        pid.step(5.0, dt=0.1, derivative_of=float("nan"))


def test_pid_derivative_filter_first_order_response():
    pid = PID(kp=0.0, kd=1.0, derivative_tau_s=0.01)
    pid.step(0.0, dt=0.01)
    # raw = (1 - 0) / 0.01 = 100; a = dt / (tau + dt) = 0.5 -> D = 0 + 0.5 * (100 - 0) = 50
    assert pid.step(1.0, dt=0.01) == pytest.approx(50.0)
    # raw = 0 -> D = 50 + 0.5 * (0 - 50) = 25, then 12.5: the filter's exponential decay
    assert pid.step(1.0, dt=0.01) == pytest.approx(25.0)
    assert pid.step(1.0, dt=0.01) == pytest.approx(12.5)


def test_pid_output_limits_clamp_and_flag():
    pid = PID(kp=10.0, output_limits=(-1.0, 2.0))
    assert pid.step(1.0, dt=0.1) == 2.0 and pid.saturated  # 10 clamped to 2
    assert pid.step(-1.0, dt=0.1) == -1.0 and pid.saturated  # -10 clamped to -1
    assert pid.step(0.05, dt=0.1) == pytest.approx(0.5) and not pid.saturated


def test_pid_anti_windup_stops_integral_growth_in_saturation():
    limited = PID(kp=0.0, ki=1.0, output_limits=(-1.0, 1.0))
    free = PID(kp=0.0, ki=1.0)
    for _ in range(10):
        limited.step(1.0, dt=1.0)
        free.step(1.0, dt=1.0)
    # step 1: I = 1 (output 1, at the limit); steps 2..10 would push past the limit: I stays 1
    assert limited.integral == pytest.approx(1.0)
    assert free.integral == pytest.approx(10.0)
    # the error reverses: the limited PID leaves saturation at once (I = 1 - 0.5 = 0.5) ...
    assert limited.step(-0.5, dt=1.0) == pytest.approx(0.5)
    # ... whereas a wound-up integral (10 - 0.5 = 9.5) would still sit at the limit
    wound = PID(kp=0.0, ki=1.0, output_limits=(-1.0, 1.0))
    wound.integral = 10.0
    assert wound.step(-0.5, dt=1.0) == 1.0


def test_pid_integral_limit_bounds_the_integral_term():
    pid = PID(kp=0.0, ki=2.0, integral_limit=3.0)
    # ki * I: 2*1 = 2, 2*2 = 4 -> 3, stays 3 (I held at 1.5)
    assert [pid.step(1.0, dt=1.0) for _ in range(3)] == pytest.approx([2.0, 3.0, 3.0])
    assert pid.integral == pytest.approx(1.5)
    assert pid.step(-1.0, dt=1.0) == pytest.approx(1.0)  # 2 * (1.5 - 1)


def test_pid_reset_and_bad_input():
    pid = PID(kp=1.0, ki=1.0, kd=1.0)
    pid.step(1.0, 0.1)
    pid.step(2.0, 0.1)
    pid.reset()
    assert pid.integral == 0.0 and pid.step(1.0, 0.1) == pytest.approx(1.0 + 0.1)  # no D kick after reset
    with pytest.raises(ValueError):
        pid.step(1.0, 0.0)
    with pytest.raises(ValueError):
        pid.step(float("nan"), 0.1)
    with pytest.raises(ValueError):
        PID(kp=-1.0)
    with pytest.raises(ValueError):
        PID(kp=1.0, output_limits=(1.0, -1.0))


# -- grasp frame and shear rate ----------------------------------------------------------------------


def test_grasp_frame_sums_over_fingers():
    forces = {
        "thumb": (0.5, -1.0, 2.0),
        "index": (-0.2, 0.4, 1.5),
        "middle": (0.1, 0.3, 1.0),
        "ring": (0.0, 0.2, 0.5),
        "little": (0.3, 0.1, 0.25),
    }
    frame = GraspFrame.from_fingers(forces)
    # fx: 0.5 - 0.2 + 0.1 + 0 + 0.3 = 0.7; fy: -1 + 0.4 + 0.3 + 0.2 + 0.1 = 0.0
    # fz: 2 + 1.5 + 1 + 0.5 + 0.25 = 5.25
    assert (frame.fx_n, frame.fy_n, frame.fz_n) == pytest.approx((0.7, 0.0, 5.25))
    assert frame.fingers == ("thumb", "index", "middle", "ring", "little")
    # a sum, not an average: five identical fingertips give five times one
    five = GraspFrame.from_fingers({f: (1.0, 2.0, 3.0) for f in forces})
    assert (five.fx_n, five.fy_n, five.fz_n) == (5.0, 10.0, 15.0)


def test_grasp_frame_rejects_bad_forces():
    with pytest.raises(ValueError):
        GraspFrame.from_fingers({})
    with pytest.raises(ValueError, match="index"):
        GraspFrame.from_fingers({"index": (1.0, 2.0)})
    with pytest.raises(ValueError, match="thumb"):
        GraspFrame.from_fingers({"thumb": (1.0, float("nan"), 0.0)})


def test_shear_rate_waits_for_a_sample_window_back():
    rate = ShearRate()  # window 50
    results = [rate.push(i / 60, 0.0, 0.1 * i) for i in range(50)]
    assert results == [None] * 50 and not rate.ready
    # the 51st sample (index 50) has one 50 samples back: (5.0 - 0.0) / (50/60 - 0) = 6.0 N/s
    assert rate.push(50 / 60, 0.0, 5.0) == pytest.approx((0.0, 6.0))
    assert rate.ready


def test_shear_rate_of_a_known_ramp():
    rate = ShearRate(window=50)
    for i in range(200):
        t = i / 60
        result = rate.push(t, 0.5 * t, 1.0 - 2.0 * t)  # Fx = 0.5 t, Fy = 1 - 2 t
    assert result == pytest.approx((0.5, -2.0))  # N/s, whatever the window


def test_shear_rate_divides_by_the_time_actually_spanned():
    rate = ShearRate(window=2)
    rate.push(0.0, 0.0, 0.0)
    rate.push(0.1, 1.0, 0.0)
    assert rate.push(0.4, 3.0, 0.0) == pytest.approx((7.5, 0.0))  # (3 - 0) / (0.4 - 0.0)
    assert rate.push(0.5, 5.0, 0.0) == pytest.approx((10.0, 0.0))  # (5 - 1) / (0.5 - 0.1): window slides
    with pytest.raises(ValueError, match="not after"):
        rate.push(0.5, 5.0, 0.0)
    rate.reset()
    assert not rate.ready and len(rate) == 0


def test_least_squares_shear_rate_fits_the_window_at_its_own_times_and_scatters_less():
    from control_pc.experiments.metrics import backward_rate

    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.012, 0.022, 3000))  # a loop's uneven ticks
    fy = 0.3 * t + rng.normal(0.0, 0.002, t.size)  # 0.3 N/s under 2 mN of white noise
    fit, diff = ShearRate(window=10, method="least_squares"), ShearRate(window=10)
    rates = []
    for i, (ti, yi) in enumerate(zip(t, fy)):
        got = fit.push(ti, 0.0, yi)
        diff.push(ti, 0.0, yi)
        if i < 10:
            assert got is None
            continue
        tw, yw = t[i - 10:i + 1], fy[i - 10:i + 1]
        assert got[1] == pytest.approx(np.polyfit(tw, yw, 1)[0], rel=1e-9)  # the window's own line
        rates.append((got[1], diff.rate[1]))
    rates = np.array(rates)
    assert np.mean(rates[:, 0]) == pytest.approx(0.3, abs=0.01)
    assert np.std(rates[:, 0]) < 0.8 * np.std(rates[:, 1])  # white noise: 0.67 of the difference's at 10
    offline = backward_rate(t, fy, 10, "least_squares")  # the metrics' offline twin agrees
    assert np.all(np.isnan(offline[:10])) and np.allclose(offline[10:], rates[:, 0])
    with pytest.raises(ValueError, match="rate method"):
        ShearRate(window=10, method="median")
    with pytest.raises(ConfigError, match="rate must be one of"):
        load_gains(overrides={"force_feedback.rate": "lsq"})
    gains = load_gains(overrides={"gravity_scaled.rate": "least_squares"})
    assert gains.gravity_scaled.rate == "least_squares" and gains.force_feedback.rate == "difference"


def test_shear_rate_over_seconds_keeps_its_span_when_the_ticks_are_uneven():
    rng = np.random.default_rng(4)
    even, by_samples = ShearRate(window_s=0.25), ShearRate(window=15)
    for i in range(200):  # 60 Hz: the 0.25 s window is the 15-sample one, sample for sample
        y = rng.normal()
        assert even.push(i / 60, 0.0, y) == by_samples.push(i / 60, 0.0, y)
    t = np.cumsum(rng.choice([0.005, 0.017, 0.045], 2000))  # a loaded machine's ticks
    timed, counted = ShearRate(window_s=0.25), ShearRate(window=15)
    assert timed.span_s is None  # nothing taken yet
    spans_timed, spans_counted = [], []
    for ti in t:
        if timed.push(ti, 0.0, 2.0 * ti) is not None:
            assert timed.rate[1] == pytest.approx(2.0)  # a steady 2 N/s, whatever the ticks
            spans_timed.append(timed.span_s)
        if counted.push(ti, 0.0, 2.0 * ti) is not None:
            spans_counted.append(counted.span_s)
    assert min(spans_timed) >= 0.25 - 1e-6 and max(spans_timed) < 0.25 + 0.045 + 1e-9
    assert max(spans_counted) - min(spans_counted) > 0.3  # 15 ticks: 0.1 s to 0.5 s and more
    with pytest.raises(ValueError, match="window_s"):
        ShearRate(window_s=0.0)
    with pytest.raises(ConfigError, match="window_s"):
        load_gains(overrides={"force_feedback.window_s": -0.25})
    # the window is one field, in seconds: samples are refused with the conversion
    with pytest.raises(ConfigError, match=r"'force_feedback.window' \(samples\) is not a gains key.*"
                                          r"10 samples at 60 Hz is window_s: 0.16667"):
        load_gains(overrides={"force_feedback.window": 10})
    with pytest.raises(ConfigError, match="'gravity_scaled.window'"):
        load_gains(overrides={"gravity_scaled.window": 15, "gravity_scaled.window_s": 0.25})
    with pytest.raises(ConfigError, match="key 'window_s'"):
        load_gains(overrides={"gravity_scaled.window_s": None})


# -- gravity angles ----------------------------------------------------------------------------------


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(b):
    c, s = math.cos(b), math.sin(b)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(g):
    c, s = math.cos(g), math.sin(g)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@pytest.mark.parametrize("angles", [(0.3, -0.7, 1.9), (math.pi / 2, 0.0, 0.0), (-2.0, 0.4, -0.1)])
def test_scipy_static_xyz_is_rz_ry_rx(angles):
    alpha, beta, gamma = angles
    expected = _rz(gamma) @ _ry(beta) @ _rx(alpha)
    assert Rotation.from_euler("xyz", angles).as_matrix() == pytest.approx(expected, abs=1e-12)
    # and the paper's axes from the explicit product give the same angles
    x_axis, y_axis = expected @ [1, 0, 0], expected @ [0, -1, 0]
    manual = (math.acos(np.dot(x_axis, [0, 0, -1])), math.acos(np.dot(y_axis, [0, 0, -1])))
    assert gravity_angles(angles) == pytest.approx(manual, abs=1e-9)


def test_scale_is_the_triangle_wave():
    thetas = (0.0, math.pi / 3, math.pi / 2, math.pi)
    assert [scale(t) for t in thetas] == pytest.approx([1.0, 1 / 3, 0.0, -1.0])


def test_hand_upright():
    theta = gravity_angles([90 * DEG, 0.0, 0.0])
    assert degrees(theta) == pytest.approx((90.0, 0.0), abs=1e-9)
    assert (scale(theta[0]), scale(theta[1])) == pytest.approx((0.0, 1.0), abs=1e-12)
    assert degrees(gravity_angles(upright_rotation())) == pytest.approx((90.0, 0.0), abs=1e-9)


def test_hand_on_its_side():
    on_side = upright_rotation() * Rotation.from_euler("z", -90 * DEG)
    theta = gravity_angles(on_side)
    assert degrees(theta) == pytest.approx((0.0, 90.0), abs=1e-6)
    assert (scale(theta[0]), scale(theta[1])) == pytest.approx((1.0, 0.0), abs=1e-9)
    assert gravity_angles(rotate_about_grasp_z(upright_rotation(), -90 * DEG)) == pytest.approx(theta)


def test_hand_upside_down():
    theta = gravity_angles(rotate_about_grasp_z(upright_rotation(), 180 * DEG))
    assert degrees(theta)[1] == pytest.approx(180.0, abs=1e-6)
    assert scale(theta[1]) == pytest.approx(-1.0, abs=1e-9)


def test_pour_about_grasp_z_decreases_theta_x_and_increases_theta_y():
    # x' = (cos phi, 0, sin phi), y' = (sin phi, 0, -cos phi): theta_x = acos(-sin phi), theta_y = |phi|
    theta = gravity_angles(rotate_about_grasp_z(upright_rotation(), -120 * DEG))
    assert degrees(theta) == pytest.approx((30.0, 120.0), abs=1e-6)
    assert (scale(theta[0]), scale(theta[1])) == pytest.approx((2 / 3, -1 / 3))
    path = [gravity_angles(rotate_about_grasp_z(upright_rotation(), -a * DEG)) for a in range(0, 91, 10)]
    assert all(np.diff([p[0] for p in path]) < 0) and all(np.diff([p[1] for p in path]) > 0)


def test_rotation_from_rotvec_and_ur_pose():
    upright = gravity_angles(rotation_from_rotvec([math.pi / 2, 0.0, 0.0]))
    assert degrees(upright) == pytest.approx((90.0, 0.0), abs=1e-9)
    pose = [0.4, -0.1, 0.3, math.pi / 2, 0.0, 0.0]
    assert gravity_angles(rotation_from_ur_pose(pose)) == pytest.approx(upright)
    # a wrist-to-grasp rotation composes on the right (in the wrist frame)
    on_side = rotation_from_ur_pose(pose, R_wrist_from_grasp=Rotation.from_euler("z", -90 * DEG))
    assert degrees(gravity_angles(on_side)) == pytest.approx((0.0, 90.0), abs=1e-6)
    with pytest.raises(ValueError):
        rotation_from_ur_pose([0.0, 0.0, 0.0])


def test_as_rotation_accepts_a_matrix_and_rejects_other_shapes():
    matrix = _rx(90 * DEG)
    assert degrees(gravity_angles(matrix)) == pytest.approx((90.0, 0.0), abs=1e-9)
    assert isinstance(as_rotation(matrix), Rotation)
    with pytest.raises(ValueError):
        gravity_angles([1.0, 2.0])


# -- gentle grasp ------------------------------------------------------------------------------------


def test_gentle_grasp_closes_while_no_contact():
    grasp = GentleGrasp()  # k_approach 0.05, max step 100, limits (0, 19000)
    assert grasp.step(1.0, 0.0) == 100.0  # 0.05 * 19000 = 950 -> clamped to 100
    assert grasp.state == APPROACH
    assert grasp.step(1.0, 18500.0) == pytest.approx(18525.0)  # 0.05 * (19000 - 18500) = 25
    assert grasp.step(0.99, 19000.0) == 19000.0  # at the closed limit, no further
    assert grasp.step(0.98, 5000.0) == 5100.0  # SSIM == threshold still counts as no contact


def test_gentle_grasp_contact_law_below_threshold():
    grasp = GentleGrasp()  # set point 0.93, k_contact 400 ticks per unit SSIM, max 30 ticks
    assert grasp.step(0.97, 5000.0) == pytest.approx(5016.0)  # 400 * (0.97 - 0.93) = 16
    assert grasp.state == CONTACT
    assert grasp.step(0.979, 5000.0) == pytest.approx(5019.6)  # 400 * 0.049 = 19.6, not the approach's 100


def test_gentle_grasp_opens_when_deformed_too_much():
    grasp = GentleGrasp()
    assert grasp.step(0.90, 5000.0) == pytest.approx(4988.0)  # 400 * (0.90 - 0.93) = -12: opens
    assert grasp.step(0.50, 5000.0) == pytest.approx(4970.0)  # 400 * -0.43 = -172 -> clamped to -30
    assert grasp.state == CONTACT


def test_gentle_grasp_established_after_hold_ticks_and_latches():
    grasp = GentleGrasp(GentleGraspConfig(hold_ticks=3, tolerance=0.005))
    grasp.step(0.932, 6000.0)
    grasp.step(0.932, 6000.0)
    grasp.step(0.95, 6000.0)  # leaves the tolerance: the count restarts
    grasp.step(0.931, 6000.0)
    grasp.step(0.929, 6000.0)
    assert grasp.state == CONTACT and not grasp.established
    target = grasp.step(0.932, 6000.0)  # third tick in a row inside +-0.005
    assert grasp.state == ESTABLISHED and grasp.established
    assert target == pytest.approx(6000.8)  # 400 * 0.002
    assert grasp.step(0.5, 1234.0) == target  # latched: holds the last target
    grasp.reset()
    assert grasp.state == APPROACH


def test_gentle_grasp_clamps_to_the_hand_limits():
    grasp = GentleGrasp(position_limits_ticks=(100, 12000))
    assert grasp.step(0.5, 110.0) == 100.0  # would open to 80
    assert grasp.step(0.97, 11995.0) == 12000.0  # would close to 12011
    with pytest.raises(ValueError):
        GentleGrasp(position_limits_ticks=(100, 100))


# -- force feedback (experiment 1) -------------------------------------------------------------------


#: the paper's 50-sample window at these tests' 50 Hz (dt = 0.02 s)
FF50 = ForceFeedbackConfig(window_s=50 * 0.02)
PAIR50 = GravityScaledConfig(window_s=50 * 0.02)


def _run(controller, fy_of_t, n, dt=0.02, fx_of_t=lambda t: 0.0, position=8000.0):
    outputs = []
    for i in range(n):
        t = i * dt
        outputs.append(controller.step(t, GraspFrame(fx_of_t(t), fy_of_t(t), 3.0), position))
    return outputs


def test_force_feedback_does_nothing_until_the_window_is_full():
    ff = ForceFeedback(FF50)
    outs = _run(ff, lambda t: 5.0 * t, 50)  # a fast ramp, but only 50 samples
    assert not any(o.ready for o in outs)
    assert all(o.position_ticks == 8000.0 and o.u == 0.0 and o.delta_fy_n_per_s is None for o in outs)
    out = ff.step(50 * 0.02, GraspFrame(0.0, 5.0, 3.0), 8000.0)  # the 51st sample
    assert out.ready and out.delta_fy_n_per_s == pytest.approx(5.0)
    assert out.position_ticks > 8000.0


def test_force_feedback_hand_computed_step():
    ff = ForceFeedback(FF50)  # Kp 110, Ki 0.05, Kd 0.01, no derivative filter
    outs = _run(ff, lambda t: 0.0 if t < 1.01 else 1.0, 53)  # Fy steps 0 -> 1 N at sample 51 (t = 1.02)
    # sample 50: the window is full, dFy = 0, the PID's first step: no motion
    assert outs[50].ready and outs[50].u == 0.0 and outs[50].position_ticks == 8000.0
    # sample 51: dFy = (1 - 0) / (1.02 - 0.02) = 1 N/s; P = 110, I = 0.05 * (1 * 0.02) = 0.001,
    # D = 0.01 * (1 - 0) / 0.02 = 0.5 -> u = 110.501 ticks/s; position += 110.501 * 0.02 = 2.21002
    assert outs[51].delta_fy_n_per_s == pytest.approx(1.0)
    assert outs[51].u == pytest.approx(110.501)
    assert outs[51].position_ticks == pytest.approx(8002.21002)
    # sample 52: dFy = (1 - 0) / (1.04 - 0.04) = 1; P = 110, I = 0.05 * 0.04 = 0.002, D = 0
    # u = 110.002 -> position += 2.20004
    assert outs[52].u == pytest.approx(110.002)
    assert outs[52].position_ticks == pytest.approx(8004.41006)


def test_force_feedback_constant_shear_gives_no_motion():
    ff = ForceFeedback(FF50)
    outs = _run(ff, lambda t: 2.5, 300)
    assert all(o.position_ticks == 8000.0 for o in outs)
    assert all(o.delta_fy_n_per_s == 0.0 for o in outs[50:])


def _ramp_then_hold(t, start=1.5, duration=1.0, added_n=1.0):
    return added_n * min(max((t - start) / duration, 0.0), 1.0)


def _late_load(t):
    return _ramp_then_hold(t, start=2.0)


@pytest.mark.parametrize("rate_hz", [30.0, 60.0])
def test_force_feedback_tightens_in_proportion_to_the_shear_added(rate_hz):
    # P only (and D, which sums to kd * (last error - first error) = 0): the position integrates
    # kp * dFy dt = kp / n * sum(F[k] - F[k-n]) over the window's n samples, which telescopes to
    # kp * (mean of the last n F - mean of the first n F) = 110 * (1 - 0) ticks, at any loop rate
    # (the load starts after the first 1 s window and is steady for the last)
    config = dataclasses.replace(FF50, pid=PIDGains(kp=110.0, ki=0.0, kd=0.01))
    outs = _run(ForceFeedback(config), _late_load, int(8 * rate_hz), dt=1 / rate_hz)
    assert outs[-1].delta_fy_n_per_s == pytest.approx(0.0, abs=1e-12)  # the load is steady again ...
    assert outs[-1].position_ticks == pytest.approx(8110.0, abs=1e-6)  # ... and the grasp holds, tighter


def test_force_feedback_sign_tightens_on_more_load_and_loosens_on_less():
    up = _run(ForceFeedback(FF50), lambda t: 0.5 * t, 200)
    down = _run(ForceFeedback(FF50), lambda t: -0.5 * t, 200)
    assert all(np.diff([o.position_ticks for o in up[50:]]) > 0)
    assert all(np.diff([o.position_ticks for o in down[50:]]) < 0)
    assert up[-1].u > 0 > down[-1].u


def test_force_feedback_ignores_x_shear_unless_weighted():
    ignoring = _run(ForceFeedback(FF50), lambda t: 0.0, 120, fx_of_t=lambda t: 0.5 * t)
    assert ignoring[-1].position_ticks == 8000.0 and ignoring[-1].delta_fx_n_per_s == pytest.approx(0.5)
    weighted = ForceFeedback(dataclasses.replace(FF50, x_weight=1.0))
    assert _run(weighted, lambda t: 0.0, 120, fx_of_t=lambda t: 0.5 * t)[-1].position_ticks > 8000.0


def test_force_feedback_derivative_over_its_own_shorter_window():
    """With ``derivative_window_s`` the D term differentiates the shear rate over that window: after
    the load starts to rise it acts over the short window's ticks, where the paper's PID
    differentiates its error over the whole window's; P and I, and the error logged, are unchanged."""
    pid = PIDGains(kp=0.0, ki=0.0, kd=1.0)
    paper = ForceFeedback(ForceFeedbackConfig(pid=pid, window_s=10 * 0.02))
    short = ForceFeedback(ForceFeedbackConfig(pid=pid, window_s=10 * 0.02, derivative_window_s=3 * 0.02))
    load = lambda t: 0.0 if t < 0.5 else 2.0 * (t - 0.5)  # noqa: E731 - a ramp of 2 N/s from t = 0.5 s
    a, b = _run(paper, load, 60), _run(short, load, 60)
    assert [o.delta_fy_n_per_s for o in a] == [o.delta_fy_n_per_s for o in b]
    kicked = lambda outs: [i for i, o in enumerate(outs) if o.ready and abs(o.u) > 1e-9]  # noqa: E731
    # the ramp's kink at sample 25: the 10-sample rate climbs from 0 to 2 N/s over samples 26-35,
    # the 3-sample rate over samples 26-28 (kd * 2 N/s / 3 samples / 0.02 s each)
    assert kicked(a) == list(range(26, 36))
    assert kicked(b) == [26, 27, 28]
    assert b[26].u == pytest.approx(1.0 * (2.0 / 3) / 0.02)
    with pytest.raises(ValueError, match="derivative_window_s"):
        ForceFeedbackConfig(derivative_window_s=-0.1)


def _step_then_back(t):
    return 0.0 if t < 1.1 else (3.0 if t < 2.5 else 0.0)  # 3 N of shear at once, gone 1.4 s later


def test_force_feedback_closing_rate_cap_drops_what_it_asks_beyond_and_leaves_opening_alone():
    free = _run(ForceFeedback(FF50), _step_then_back, 250)
    capped_config = dataclasses.replace(FF50, max_closing_rate_ticks_per_s=100.0)
    capped = _run(ForceFeedback(capped_config), _step_then_back, 250)
    rate = lambda outs: np.diff([o.position_ticks for o in outs]) / 0.02  # noqa: E731 - ticks/s
    assert rate(free).max() > 300.0  # the PID asks 110 x 3 = 330 ticks/s and more while the step is in
    assert rate(capped).max() == pytest.approx(100.0)  # ... the capped command closes at 100 at most
    # the same PID runs under the cap: the shear rate and its output are those of the free controller
    assert [o.u for o in capped] == pytest.approx([o.u for o in free])
    # what it asked beyond the cap is dropped, not owed: it holds less grip once the load is steady
    closed = lambda outs: max(o.position_ticks for o in outs) - 8000.0  # noqa: E731
    assert closed(free) == pytest.approx(110.0 * 3.0, rel=0.01) and closed(capped) < 0.9 * closed(free)
    # opening is not capped: the load's going opens the capped hand as fast as the free one
    assert rate(capped).min() == pytest.approx(rate(free).min()) and rate(capped).min() < -300.0
    assert capped[-1].position_ticks < 8000.0 - 0.5 * closed(free)  # it gave back all it took, and more
    with pytest.raises(ValueError, match="max_closing_rate_ticks_per_s"):
        ForceFeedbackConfig(max_closing_rate_ticks_per_s=0.0)


def test_force_feedback_command_stays_within_the_hand_limits():
    ff = ForceFeedback(position_limits_ticks=(0, 8050))
    outs = _run(ff, lambda t: 10.0 * t, 300)  # a huge load: 1100 ticks/s
    assert max(o.position_ticks for o in outs) == 8050.0


# -- gravity-scaled pair (experiment 2) --------------------------------------------------------------


def _run_pair(pair, rotation, fx_of_t, fy_of_t, n=200, dt=0.02):
    return [pair.step(i * dt, GraspFrame(fx_of_t(i * dt), fy_of_t(i * dt), 3.0), rotation, 8000.0)
            for i in range(n)]


def _fx_wiggle(t):
    return 0.3 * math.sin(7 * t) + 0.2 * t


def _fy_load(t):
    return _ramp_then_hold(t, start=1.2, duration=1.0, added_n=2.0)


def test_pair_upright_reduces_to_the_y_controller():
    pair = GravityScaledPair(PAIR50)
    outs = _run_pair(pair, upright_rotation(), _fx_wiggle, _fy_load)
    y_only = ForceFeedback(dataclasses.replace(FF50, pid=pair.config.pid_y))  # Kp 110, Ki 0.05, Kd 0.01
    reference = _run(y_only, _fy_load, 200, fx_of_t=_fx_wiggle)
    assert [o.position_ticks for o in outs] == pytest.approx([r.position_ticks for r in reference], abs=1e-9)
    assert max(abs(o.u_x) for o in outs if o.ready) < 1e-12  # S_x = 0: the x-shear has no say
    assert outs[-1].position_ticks > 8200.0  # and the y load did tighten the grasp (about 110 * 2)


def test_pair_on_its_side_reduces_to_the_x_controller():
    pair = GravityScaledPair(PAIR50)
    side = rotate_about_grasp_z(upright_rotation(), -90 * DEG)
    outs = _run_pair(pair, side, _fy_load, _fx_wiggle)  # the load now pulls along x; y wiggles
    pid_x, rate, position = PID(300.0, 1.0, 0.1), ShearRate(50), 8000.0  # Appendix C, experiment 2 x gains
    for i, out in enumerate(outs):
        t = i * 0.02
        delta = rate.push(t, _fy_load(t), _fx_wiggle(t))
        if delta is not None:
            position += pid_x.step(delta[0], 0.02) * 0.02
        assert out.position_ticks == pytest.approx(position, abs=1e-6)
    assert max(abs(o.u_y) for o in outs if o.ready) < 1e-9  # S_y = 0
    assert outs[-1].position_ticks > 8500.0  # about 300 ticks per newton, 2 N added


def test_pair_upside_down_inverts_the_y_input():
    upright = _run_pair(GravityScaledPair(PAIR50), upright_rotation(), lambda t: 0.0, _fy_load)
    inverted = _run_pair(GravityScaledPair(PAIR50), rotate_about_grasp_z(upright_rotation(), math.pi),
                         lambda t: 0.0, _fy_load)
    for up, down in zip(upright[50:], inverted[50:]):
        assert down.u_y == pytest.approx(-down.delta_fy_n_per_s)  # S_y = -1
        assert down.position_ticks - 8000.0 == pytest.approx(-(up.position_ticks - 8000.0), abs=1e-6)
    # upside down the load pulls along +y and lowers Fy: the inverted input then tightens the grasp
    tightening = _run_pair(GravityScaledPair(PAIR50), rotate_about_grasp_z(upright_rotation(), math.pi),
                           lambda t: 0.0, lambda t: -_fy_load(t))
    assert tightening[-1].position_ticks > 8200.0


def test_pair_record_at_the_pour_angle():
    pour = rotate_about_grasp_z(upright_rotation(), -120 * DEG)
    outs = _run_pair(GravityScaledPair(PAIR50), pour, lambda t: 0.4 * t, lambda t: 0.9 * t, n=60)
    assert not outs[49].ready and outs[49].u_x is None and outs[49].position_ticks == 8000.0
    assert degrees((outs[0].theta_x_rad, outs[0].theta_y_rad)) == pytest.approx((30.0, 120.0), abs=1e-6)
    last = outs[-1]
    # S_x = 1 - 2 * 30/180 = 2/3, S_y = 1 - 2 * 120/180 = -1/3
    assert (last.delta_fx_n_per_s, last.delta_fy_n_per_s) == pytest.approx((0.4, 0.9))
    assert (last.u_x, last.u_y) == pytest.approx((2 / 3 * 0.4, -1 / 3 * 0.9))
    assert last.u == pytest.approx(last.pid_x_ticks_per_s + last.pid_y_ticks_per_s)


def test_pair_output_scales_apply_to_their_own_pid():
    side = rotate_about_grasp_z(upright_rotation(), -90 * DEG)  # S_x = 1, S_y = 0: only PID_x acts
    base = _run_pair(GravityScaledPair(PAIR50), side, _fy_load, lambda t: 0.0)[-1].position_ticks - 8000.0
    config = dataclasses.replace(GravityScaledPair(PAIR50).config, output_scale=2.0, output_scale_x=0.5)
    scaled = _run_pair(GravityScaledPair(config), side, _fy_load, lambda t: 0.0)[-1].position_ticks - 8000.0
    assert base > 500.0 and scaled == pytest.approx(0.5 * base)  # PID_x's scale, not PID_y's
    up = _run_pair(GravityScaledPair(PAIR50), upright_rotation(), lambda t: 0.0, _fy_load)[-1].position_ticks
    up_scaled = _run_pair(GravityScaledPair(config), upright_rotation(), lambda t: 0.0, _fy_load)
    assert up_scaled[-1].position_ticks - 8000.0 == pytest.approx(2.0 * (up - 8000.0))  # PID_y's scale


def test_pair_closing_rate_cap_bounds_both_pids_together():
    side = rotate_about_grasp_z(upright_rotation(), -45 * DEG)  # both PIDs act on the same load
    load = lambda t: 0.0 if t < 1.1 else 2.0  # noqa: E731
    free = _run_pair(GravityScaledPair(PAIR50), side, load, load)
    config = dataclasses.replace(PAIR50, max_closing_rate_ticks_per_s=150.0)
    capped = _run_pair(GravityScaledPair(config), side, load, load)
    rate = lambda outs: np.diff([o.position_ticks for o in outs]) / 0.02  # noqa: E731
    assert rate(free).max() > 400.0 and rate(capped).max() == pytest.approx(150.0)
    assert [o.u for o in capped] == pytest.approx([o.u for o in free])
    with pytest.raises(ValueError, match="max_closing_rate_ticks_per_s"):
        GravityScaledConfig(max_closing_rate_ticks_per_s=-5.0)


def _unloading(t):
    return _ramp_then_hold(t, start=1.2, duration=1.0, added_n=-2.0)  # the load goes (rice poured out)


def test_pair_floor_at_start_never_opens_past_the_gentle_grasp():
    side = rotate_about_grasp_z(upright_rotation(), -90 * DEG)
    free = _run_pair(GravityScaledPair(PAIR50), side, _unloading, lambda t: 0.0)
    assert free[-1].position_ticks < 7500.0  # the paper's pair opens by K_Px per newton unloaded
    config = dataclasses.replace(GravityScaledPair(PAIR50).config, floor_at_start=True)
    pair = GravityScaledPair(config)
    floored = _run_pair(pair, side, _unloading, lambda t: 0.0)
    assert pair.floor_ticks == 8000.0  # where it started: the seed on its first full window
    assert min(o.position_ticks for o in floored) == 8000.0
    # it still closes for a load, and gives back what it took down to the floor, not past it
    there_and_back = _run_pair(GravityScaledPair(config), side,
                               lambda t: _fy_load(t) + _ramp_then_hold(t, 2.4, 1.0, -3.0), lambda t: 0.0,
                               n=300)
    assert max(o.position_ticks for o in there_and_back) > 8400.0  # about 300 ticks per newton
    assert there_and_back[-1].position_ticks == 8000.0
    pair.reset()
    assert pair.floor_ticks is None


# -- leader-follower (experiment 3) ------------------------------------------------------------------


def _follower(**changes):
    lf = LeaderFollower(dataclasses.replace(LeaderFollowerConfig(), **changes))
    lf.reset(baseline=GraspFrame(0.0, 0.0, 0.0))
    return lf


def test_leader_follower_hand_computed_speeds_at_1_n():
    lf = _follower()
    # x: 500 * 1 * 1 / 20 = 25 mm/s; y the same; z: 1500 * 1 * 1 / 60 = 25 mm/s
    assert lf.step(GraspFrame(1.0, 0.0, 0.0)).velocity_m_s == pytest.approx((0.025, 0.0, 0.0))
    assert lf.step(GraspFrame(0.0, 1.0, 0.0)).velocity_m_s == pytest.approx((0.0, 0.025, 0.0))
    assert lf.step(GraspFrame(0.0, 0.0, 1.0)).velocity_m_s == pytest.approx((0.0, 0.0, 0.025))
    # 2 N on x: 500 * 2 * 2 / 20 = 100 mm/s
    assert lf.step(GraspFrame(2.0, 0.0, 0.0)).velocity_m_s == pytest.approx((0.1, 0.0, 0.0))


def test_leader_follower_hand_computed_speeds_at_5_n_without_the_clamp():
    lf = _follower(max_speed_m_s=1.0)
    # x: 500 * 5 * 5 / 20 = 625 mm/s; z: 1500 * 5 * 5 / 60 = 625 mm/s
    assert lf.step(GraspFrame(5.0, 0.0, 0.0)).velocity_m_s == pytest.approx((0.625, 0.0, 0.0))
    assert lf.step(GraspFrame(0.0, 0.0, 5.0)).velocity_m_s == pytest.approx((0.0, 0.0, 0.625))


def test_leader_follower_deadband_below_0_2_n():
    lf = _follower()
    assert lf.step(GraspFrame(0.19, -0.19, 0.199)).velocity_m_s == (0.0, 0.0, 0.0)
    # at 0.2 N the law applies unshifted: 500 * 0.2 * 0.2 / 20 = 1 mm/s; the other axes stay still
    assert lf.step(GraspFrame(0.2, 0.1, 0.0)).velocity_m_s == pytest.approx((0.001, 0.0, 0.0))


def test_leader_follower_constant_gain_baseline_keeps_the_deadband():
    """The constant-gain baseline differs from k(F) in the gain alone: the same 0.2 N deadband."""
    lf = _follower(gain_law="constant")
    assert lf.step(GraspFrame(0.19, -0.19, 0.199)).velocity_m_s == (0.0, 0.0, 0.0)
    # at and above 0.2 N the constant gain: 500 / 20 * 0.2 = 5 mm/s; 1500 / 60 * -0.5 = -12.5 mm/s
    assert lf.step(GraspFrame(0.2, 0.1, -0.5)).velocity_m_s == pytest.approx((0.005, 0.0, -0.0125))
    assert lf.step(GraspFrame(2.0, 0.0, 0.0)).velocity_m_s == pytest.approx((0.05, 0.0, 0.0))  # linear


def test_leader_follower_sign_and_f_abs_f_symmetry():
    lf = _follower()
    forward = lf.step(GraspFrame(1.5, -0.8, 2.0)).velocity_m_s
    backward = lf.step(GraspFrame(-1.5, 0.8, -2.0)).velocity_m_s
    assert backward == pytest.approx(tuple(-v for v in forward))
    assert np.sign(forward).tolist() == [1.0, -1.0, 1.0]
    single = lf.step(GraspFrame(1.0, 0.0, 0.0)).velocity_m_s[0]
    double = lf.step(GraspFrame(2.0, 0.0, 0.0)).velocity_m_s[0]
    assert double == pytest.approx(4 * single)  # F|F|: twice the force, four times the speed


def test_leader_follower_clamps_the_speed_keeping_the_direction():
    lf = _follower()  # max 0.25 m/s
    out = lf.step(GraspFrame(3.0, 4.0, 0.0))  # 225 mm/s and 400 mm/s: 459 mm/s, too fast
    vx, vy, vz = out.velocity_m_s
    assert out.clamped and math.hypot(vx, vy) == pytest.approx(0.25) and vz == 0.0
    assert vy / vx == pytest.approx(400 / 225)
    assert lf.step(GraspFrame(5.0, 0.0, 0.0)).velocity_m_s == pytest.approx((0.25, 0.0, 0.0))


def test_leader_follower_forces_relative_to_the_starting_grasp():
    lf = LeaderFollower()
    assert lf.step(GraspFrame(0.1, 3.0, 4.0)).velocity_m_s == (0.0, 0.0, 0.0)  # baseline: grasp + weight
    out = lf.step(GraspFrame(0.1, 3.0, 6.0))  # the leader pushes 2 N along z: 1500 * 2 * 2 / 60 = 100 mm/s
    assert out.force_n == pytest.approx((0.0, 0.0, 2.0))
    assert out.velocity_m_s == pytest.approx((0.0, 0.0, 0.1))
    # without the shear baseline the weight's 3 N of Fy would drive the arm: 500 * 3 * 3 / 20 = 225 mm/s
    raw = LeaderFollower(dataclasses.replace(LeaderFollowerConfig(), subtract_shear_baseline=False))
    raw.step(GraspFrame(0.0, 3.0, 4.0))
    assert raw.step(GraspFrame(0.0, 3.0, 4.0)).velocity_m_s == pytest.approx((0.0, 0.225, 0.0))


def test_leader_follower_axis_signs():
    lf = _follower(axis_signs=(1.0, -1.0, 1.0))
    assert lf.step(GraspFrame(0.0, 1.0, 0.0)).velocity_m_s == pytest.approx((0.0, -0.025, 0.0))


def test_velocity_to_base_frame():
    # upright: grasp x -> base x, grasp y -> base z, grasp z -> base -y
    assert velocity_to_base((0.1, 0.0, 0.0), upright_rotation()) == pytest.approx([0.1, 0.0, 0.0])
    assert velocity_to_base((0.0, 0.1, 0.0), upright_rotation()) == pytest.approx([0.0, 0.0, 0.1])
    assert velocity_to_base((0.0, 0.0, 0.1), upright_rotation()) == pytest.approx([0.0, -0.1, 0.0])
    with pytest.raises(ValueError):
        velocity_to_base((1.0, 2.0), upright_rotation())


# -- gains config ------------------------------------------------------------------------------------


def test_gains_file_holds_the_papers_table():
    gains = load_gains()
    defaults = ControlGains()
    # the file holds the paper's table; the gentle grasp (no numbers in the paper) is calibrated to
    # the simulated fingertips there, the leader's y axis is flipped for the sensors' Fy sign, and
    # exp1's shear-rate window, output scale and K_D are tuned to the paper's criteria with a frame
    # of latency (docs/experiments.md)
    paper_kd = dataclasses.replace(gains.force_feedback.pid, kd=0.01)
    assert dataclasses.replace(gains.force_feedback, window_s=50 / 60, output_scale=1.0,
                               pid=paper_kd, derivative_window_s=None,
                               max_closing_rate_ticks_per_s=None, grip_ceiling=None, slip_floor=None,
                               rate_allowance=None) == defaults.force_feedback
    # ... a ceiling from the nominal cup's crush line: all of it, 0.75 after a fast shear rate
    ceiling = gains.force_feedback.grip_ceiling
    assert (ceiling.fraction, ceiling.fast_fraction) == (1.0, 0.75)
    assert dataclasses.replace(ceiling, fast_fraction=None) == GripCeilingConfig()
    assert (ceiling.crush_empty_n, ceiling.crush_full_n) == (1.8, 9.0)
    # ... a rate allowance that lets a slow load's shear rise at 0.18 N/s, over a slip floor
    assert gains.force_feedback.rate_allowance == RateAllowanceConfig()
    assert gains.force_feedback.slip_floor == SlipFloorConfig(friction=0.4)
    # ... and no cap on the closing rate in exp1 (docs/robustness.md: it did not pass more on a fresh seed)
    assert gains.force_feedback.max_closing_rate_ticks_per_s is None
    assert (gains.force_feedback.window_s, gains.force_feedback.output_scale) == (0.25, 3.0)
    # ... and its derivative differentiates the shear rate over 10 samples of 60 Hz, not 15
    assert gains.force_feedback.derivative_window_s == pytest.approx(10 / 60.0, abs=1e-4)
    assert defaults.force_feedback.derivative_window_s is None
    # the window is 15 samples at 60 Hz (the camera's rate, lock-step's ticks)
    assert gains.force_feedback.window_s * 60 == pytest.approx(15)
    # exp2's pair: PID_y takes exp1's K_D, window and output scale, PID_x the scale that gives it
    # PID_y's ticks per newton, and the hand does not open past the gentle grasp (configs/gains.yaml)
    pair_tuned = gains.gravity_scaled
    assert dataclasses.replace(pair_tuned, window_s=50 / 60, output_scale=1.0, output_scale_x=1.0,
                               floor_at_start=False, pid_y=dataclasses.replace(pair_tuned.pid_y, kd=0.01),
                               max_closing_rate_ticks_per_s=None, grip_ceiling=None,
                               slip_floor=None) == defaults.gravity_scaled
    # ... with the same cup's ceiling at 0.75 throughout and a slip floor at a friction of 0.4
    assert pair_tuned.grip_ceiling == GripCeilingConfig(fraction=0.75)
    assert pair_tuned.slip_floor == SlipFloorConfig(friction=0.4)
    # ... and the pair closes the hand at most 800 ticks/s (its fill is a step; docs/robustness.md)
    assert pair_tuned.max_closing_rate_ticks_per_s == 800.0
    assert defaults.gravity_scaled.max_closing_rate_ticks_per_s is None
    assert (pair_tuned.window_s, pair_tuned.output_scale) == (0.25, 3.0)
    assert pair_tuned.pid_y == gains.force_feedback.pid
    assert pair_tuned.pid_x.kp * pair_tuned.output_scale_x == pytest.approx(
        pair_tuned.pid_y.kp * pair_tuned.output_scale, rel=1e-3)
    assert pair_tuned.floor_at_start and not defaults.gravity_scaled.floor_at_start
    assert dataclasses.replace(gains.leader_follower, axis_signs=(1.0, 1.0, 1.0)) == defaults.leader_follower
    assert gains.leader_follower.axis_signs == (1.0, -1.0, 1.0)
    ff, pair, lf = gains.force_feedback, gains.gravity_scaled, gains.leader_follower
    assert (ff.pid.kp, ff.pid.ki, ff.pid.kd) == (110.0, 0.05, 10.0)
    assert (pair.pid_x.kp, pair.pid_x.ki, pair.pid_x.kd) == (300.0, 1.0, 0.1)
    assert (pair.pid_y.kp, pair.pid_y.ki, pair.pid_y.kd) == (110.0, 0.05, 10.0)
    assert lf.k0 == (500.0, 500.0, 1500.0) and lf.f_max_n == (20.0, 20.0, 60.0) and lf.deadband_n == 0.2


def test_gains_unknown_key_names_file_and_key(tmp_path):
    path = tmp_path / "gains.yaml"
    path.write_text("force_feedback:\n  pid:\n    kp: 110\n    kq: 2\n")
    with pytest.raises(ConfigError, match="kq") as info:
        load_gains(path)
    assert str(path) in str(info.value)


def test_gains_non_numeric_value_names_file_and_key(tmp_path):
    path = tmp_path / "gains.yaml"
    path.write_text("gravity_scaled:\n  pid_x:\n    kp: fast\n")
    with pytest.raises(ConfigError, match="'kp'") as info:
        load_gains(path)
    assert str(path) in str(info.value) and "number" in str(info.value)


@pytest.mark.parametrize("text, key", [
    ("force_feedback:\n  pid:\n    kp: -1\n", "kp"),
    ("gentle:\n  set_point: 0.99\n", "set_point"),
    ("leader_follower:\n  k0: [500, 500]\n", "k0"),
    ("force_feedback:\n  window: 0\n", "window"),
    ("force_feedback:\n  derivative_window_s: 0\n", "derivative_window_s"),
    ("leader_follower:\n  axis_signs: [1, 2, 1]\n", "axis_signs"),
    ("- a list\n", "mapping"),
])
def test_gains_invalid_values_raise_config_error(tmp_path, text, key):
    path = tmp_path / "gains.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=key):
        load_gains(path)


def test_gains_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_gains(tmp_path / "nope.yaml")


def test_gains_overrides_nested_and_dotted():
    gains = load_gains(overrides={"force_feedback": {"pid": {"kp": 120}}, "gravity_scaled.pid_x.ki": 2})
    assert gains.force_feedback.pid.kp == 120.0 and gains.force_feedback.pid.ki == 0.05  # the rest stays
    assert gains.gravity_scaled.pid_x.ki == 2.0 and gains.gravity_scaled.pid_x.kp == 300.0
    with pytest.raises(ConfigError, match="kpp"):
        load_gains(overrides={"force_feedback.pid.kpp": 1})
    assert load_gains(default_gains_path()).force_feedback.pid.kp == 110.0  # the file itself is unchanged


@pytest.mark.parametrize("module", ["config", "pid", "grasp_frame", "gravity", "gentle", "force_feedback",
                                    "gravity_scaled", "leader_follower"])
def test_docstring_examples_run(module):
    mod = importlib.import_module(f"control_pc.controllers.{module}")
    result = doctest.testmod(mod)
    assert result.attempted > 0 and result.failed == 0


def test_gains_a_run_recorded_with_the_window_in_samples_read_as_they_ran():
    from control_pc.controllers.config import gains_from_run

    both = gains_from_run({"force_feedback": {"window": 15, "window_s": 0.25}}, "run")
    samples_only = gains_from_run({"gravity_scaled": {"window": 30, "window_s": None}}, "run")
    assert both.force_feedback.window_s == 0.25 and samples_only.gravity_scaled.window_s == 0.5
    with pytest.raises(ConfigError, match="window_s"):
        gains_from_run({"force_feedback": {"window_s": -1.0}}, "run")
