"""The trials of the paper's experiments, written once against an ``ExperimentRig`` (lock-step or
live) and the paper's procedures (Algorithms 1 and 2, Section "Experimental Methodology").

Each trial returns its metrics; the rows it recorded are in the tick log.
"""

from __future__ import annotations

import logging
from typing import Optional

import numpy as np
from scipy.spatial.transform import Rotation

from control_pc.control.adapters import (
    ForceFeedbackStep,
    GentleGraspStep,
    GravityScaledStep,
    HoldStep,
    LeaderFollowerStep,
)
from control_pc.controllers import ControlGains, ForceFeedback, GentleGrasp, GravityScaledPair, LeaderFollower
from control_pc.experiments import metrics as m
from control_pc.experiments.config import Exp1Config, Exp2Config, Exp3Config, GraspPhases
from control_pc.experiments.recording import BETWEEN_TRIALS, TickLog, column
from control_pc.experiments.rig import ExperimentRig, Idle

log = logging.getLogger(__name__)


def _f(rows: list, key: str) -> np.ndarray:
    return np.array([np.nan if v is None or v == "" else float(v) for v in column(rows, key)], float)


def _truth_flag(rows: list, key: str) -> Optional[bool]:
    values = [r.get(key) for r in rows if r.get(key) is not None]
    return bool(values[-1]) if values else None


def fresh_world(rig: ExperimentRig, ticklog: TickLog, seed: int, obj: str) -> None:
    """Stop commanding the hand, then a fresh world (cup or bar) for the next trial, and a fresh
    trial in the tick log. The last trial's controller would otherwise close the hand of the new
    world, which starts open, on the new, empty cup before the pre-grasp opens it again, and crush
    it (the live rig's loop runs on in between). The ticks the live loop logs meanwhile belong to
    no trial (phase ``reset``): neither the last trial's plot nor the next trial's metrics see the
    new world's open hand or the old world's state."""
    ticklog.set_context("", BETWEEN_TRIALS)
    rig.loop.set_controller(Idle())
    rig.experimenter.reset(seed, obj)
    ticklog.start_trial()


def establish_grasp(rig: ExperimentRig, ticklog: TickLog, trial: str, gains: ControlGains,
                    phases: GraspPhases) -> bool:
    """Pre-grasp pose, fingertip references out of contact, then the gentle grasp (Algorithm 1)."""
    ticklog.set_context(trial, "pregrasp")
    rig.loop.set_controller(Idle())
    rig.begin_pregrasp()
    rig.hand.activate()
    rig.hand.set_position(phases.pregrasp_ticks)
    rig.wait(phases.pregrasp_s)
    rig.capture_references()
    rig.wait(0.1)
    ticklog.set_context(trial, "gentle")
    rig.loop.set_controller(GentleGraspStep(GentleGrasp(gains.gentle, rig.hand.limits_ticks)))
    ok = rig.wait(phases.gentle_timeout_s, until=rig.loop.done.is_set)
    if not ok:
        log.warning("%s: the gentle grasp was not established in %.0f s", trial, phases.gentle_timeout_s)
    return ok


def grasp_to_force(rig: ExperimentRig, target_n: float, timeout_s: float = 10.0,
                   step_ticks: float = 2.0) -> float:
    """Close until the summed predicted normal force reaches ``target_n`` (a constant-grasp baseline)."""
    reached = {}

    class Close:
        command: Optional[float] = None

        def step(self, inputs):
            fz = sum(r.forces_n[2] for r in inputs.readings.values())
            if self.command is None:
                self.command = float(inputs.hand_position_ticks)
            if fz >= target_n or "ticks" in reached:
                reached.setdefault("ticks", self.command)
                return HoldStep(reached["ticks"]).step(inputs)
            self.command += step_ticks
            return HoldStep(self.command).step(inputs)

    rig.loop.set_controller(Close())
    rig.wait(timeout_s, until=lambda: "ticks" in reached)
    return float(reached.get("ticks", rig.hand.position_ticks()))


def wait_until_steady(rig: ExperimentRig, ticklog: TickLog, key: str, rate_per_s: float, window_s: float,
                      timeout_s: float) -> Optional[float]:
    """Wait (at least ``window_s``) until the logged ``key`` has changed by under ``rate_per_s`` (least
    squares over the last ``window_s``); return the seconds waited, or None at ``timeout_s``."""
    start = rig.now()

    def steady() -> bool:
        if rig.now() - start < window_s:
            return False
        rows = ticklog.tail(600)  # 10 s at 60 Hz: more than any window asked for here
        if not rows:
            return False
        t_end = float(rows[-1]["time_s"])
        recent = [r for r in rows if float(r["time_s"]) >= t_end - window_s]
        rate = m.slope_per_s(_f(recent, "time_s"), _f(recent, key))
        return bool(np.isfinite(rate) and abs(rate) < rate_per_s)

    return rig.now() - start if rig.wait(timeout_s, until=steady) else None


def _rise(rows: list) -> Optional[float]:
    """How far the hand closed under force feedback (from the start of the hold phase)."""
    held = _f([r for r in rows if r["phase"] in ("hold", "input", "after")], "hand_command_ticks")
    held = held[np.isfinite(held)]
    return float(held.max() - held[0]) if held.size else None


# ---- experiment 1 ------------------------------------------------------------------------------
def exp1_trial(rig: ExperimentRig, ticklog: TickLog, cfg: Exp1Config, gains: ControlGains, mass_g: float,
               kind: str, index: int) -> dict:
    trial = f"{kind}-{mass_g:g}g-{index + 1}"
    seed = cfg.seed + 1000 * index + int(mass_g) + (0 if kind == "step" else 7)
    fresh_world(rig, ticklog, seed, "cup")
    grasped = establish_grasp(rig, ticklog, trial, gains, cfg.grasp)
    ticklog.set_context(trial, "hold")
    rig.experimenter.remove_support()
    rig.loop.set_controller(ForceFeedbackStep(ForceFeedback(gains.force_feedback, rig.hand.limits_ticks)))
    rig.wait(cfg.grasp.settle_s)
    nominal = cfg.step_duration_s if kind == "step" else cfg.ramp_duration_s
    # a person pours: no two pours take the same time (8 s +-10% is the paper's 7-9 s ramp)
    duration = nominal * (1 + cfg.duration_spread * np.random.default_rng(seed).uniform(-1, 1))
    ticklog.set_context(trial, "input")
    t_start = rig.now()
    rig.experimenter.add_rice(mass_g / 1000.0, duration)
    rig.wait(duration)
    t_end = rig.now()
    ticklog.set_context(trial, "after")
    rig.wait(cfg.after_s)
    rows = ticklog.snapshot()
    t, dfy = _f(rows, "time_s"), _f(rows, "delta_fy_n_per_s")
    settle = m.settling_time_s(t, dfy, t_end, 0.05)
    sse = m.steady_state_error(t, dfy, t_end + settle, 2.0) if np.isfinite(settle) else float("nan")
    fz_pred, fz_true = _f(rows, "fz_sum_n"), _f(rows, "true_fz_sum_n")
    out = {
        "trial": trial, "mass_g": mass_g, "input": kind, "duration_s": duration, "grasp_established": grasped,
        "settling_time_s": settle, "steady_state_error_n_per_s": sse,
        "max_error_during_input_n_per_s": m.max_abs_between(t, dfy, t_start, t_end),
        "max_grasp_force_pred_n": float(np.nanmax(fz_pred)) if np.any(np.isfinite(fz_pred)) else None,
        "max_grasp_force_true_n": float(np.nanmax(fz_true)) if np.any(np.isfinite(fz_true)) else None,
        "crush_force_n": float(np.nanmax(_f(rows, "true_crush_force_n"))) if rows else None,
        "hand_rise_ticks": _rise(rows),
        "dropped": _truth_flag(rows, "true_dropped"), "crushed": _truth_flag(rows, "true_crushed"),
        "slid_mm": float(np.nanmax(_f(rows, "true_slid_mm"))) if rows else None,
        "stale_ticks": sum(1 for r in rows if r.get("stale")),
    }
    ff = gains.force_feedback
    out.update(_true_shear_metrics(rows, t, t_start, t_end, ff.window, ff.rate, ff.window_s))
    if kind == "step":
        out["passed"] = bool(grasped and settle <= 0.5 and not out["dropped"] and not out["crushed"])
    else:
        out["passed"] = bool(grasped and out["max_error_during_input_n_per_s"] <= 0.25
                             and not out["dropped"] and not out["crushed"])
    log.info("%s: settle %.2f s, max error %.3f N/s, max Fz %.2f N (crush %.1f), dropped %s, crushed %s",
             trial, settle, out["max_error_during_input_n_per_s"], out["max_grasp_force_true_n"] or np.nan,
             out["crush_force_n"] or np.nan, out["dropped"], out["crushed"])
    return out


def _true_shear_metrics(rows: list, t: np.ndarray, t_start: float, t_end: float, window: int,
                        rate_method: str = "difference", window_s: Optional[float] = None) -> dict:
    """The same criteria on the world's true summed shear (simulated rigs; None on the real one): a
    fingertip model that reads only part of the shear shows a smaller error than the grasp has, and
    ``shear_read_over_true`` says how much of it the fingertips read while the rice went in."""
    true_fy = _f(rows, "true_fy_sum_n")
    if not np.any(np.isfinite(true_fy)):
        return {"settling_time_true_s": None, "max_error_during_input_true_n_per_s": None,
                "shear_read_over_true": None}
    rate = m.backward_rate(t, true_fy, window, rate_method, window_s)
    return {"settling_time_true_s": m.settling_time_s(t, rate, t_end, 0.05),
            "max_error_during_input_true_n_per_s": m.max_abs_between(t, rate, t_start, t_end),
            # from just before the rice to the end of the trial, the grasp at rest at both ends
            "shear_read_over_true": m.read_over_true(t, true_fy, _f(rows, "fy_sum_n"), t_start, t[-1])}


def exp1_baseline_constant(rig: ExperimentRig, ticklog: TickLog, cfg: Exp1Config, gains: ControlGains,
                           target_n: Optional[float], hand_ticks: Optional[float], mass_g: float,
                           name: str) -> dict:
    """A constant grasp (no force feedback): at ``target_n`` of summed predicted normal force, or at
    a fixed hand position; then the stand goes and ``mass_g`` of rice is added as a step."""
    fresh_world(rig, ticklog, cfg.seed + 999, "cup")
    establish_grasp(rig, ticklog, name, gains, cfg.grasp)
    ticklog.set_context(name, "constant")
    if target_n is not None:
        hand_ticks = grasp_to_force(rig, target_n)
    rig.loop.set_controller(HoldStep(hand_ticks))
    rig.wait(1.0)
    rig.experimenter.remove_support()
    rig.wait(1.0)
    if mass_g > 0:
        rig.experimenter.add_rice(mass_g / 1000.0, cfg.step_duration_s)
    rig.wait(cfg.step_duration_s + cfg.after_s)
    rows = ticklog.snapshot()
    return {"trial": name, "hand_ticks": hand_ticks, "mass_g": mass_g,
            "grasp_force_true_n": float(np.nanmax(_f(rows, "true_fz_sum_n"))),
            "grasp_force_pred_n": float(np.nanmax(_f(rows, "fz_sum_n"))),
            "dropped": _truth_flag(rows, "true_dropped"), "crushed": _truth_flag(rows, "true_crushed")}


# ---- experiment 2 ------------------------------------------------------------------------------
def exp2_trial(rig: ExperimentRig, ticklog: TickLog, cfg: Exp2Config, gains: ControlGains, index: int,
               scaling: bool = True) -> dict:
    import dataclasses

    trial = f"{'pour' if scaling else 'pour-unscaled'}-{index + 1}"
    seed = cfg.seed + index + (0 if scaling else 500)
    fresh_world(rig, ticklog, seed, "cup")
    grasped = establish_grasp(rig, ticklog, trial, gains, cfg.grasp)
    ticklog.set_context(trial, "fill")
    rig.experimenter.remove_support()
    pair_cfg = dataclasses.replace(gains.gravity_scaled, gravity_scaling=scaling)
    rig.loop.set_controller(GravityScaledStep(GravityScaledPair(pair_cfg, rig.hand.limits_ticks)))
    rig.wait(cfg.grasp.settle_s)
    # poured in as in experiment 1, and no two pours take the same time
    fill_s = cfg.fill_duration_s * (1 + cfg.fill_spread * np.random.default_rng(seed).uniform(-1, 1))
    rig.experimenter.add_rice(cfg.mass_g / 1000.0, fill_s)
    rig.wait(fill_s + 2.0)
    start = rig.arm.tcp_pose()
    upright = Rotation.from_rotvec(start[3:6])
    poured = upright * Rotation.from_euler("z", -cfg.gamma_deg, degrees=True)  # about the grasp z
    speed = np.radians(cfg.rotation_speed_deg_s)
    ticklog.set_context(trial, "rotate")
    rig.arm.move_l([*start[:3], *poured.as_rotvec()], speed=speed, asynchronous=True)
    rig.wait(cfg.gamma_deg / cfg.rotation_speed_deg_s + 3.0, until=lambda: not rig.arm.moving())
    ticklog.set_context(trial, "pour")
    rig.wait(cfg.hold_s)
    ticklog.set_context(trial, "return")
    rig.arm.move_l(list(start), speed=speed, asynchronous=True)
    rig.wait(cfg.gamma_deg / cfg.rotation_speed_deg_s + 3.0, until=lambda: not rig.arm.moving())
    ticklog.set_context(trial, "after")
    rig.wait(cfg.after_s)
    rows = ticklog.snapshot()
    fz_true = _f(rows, "true_fz_sum_n")
    rot = [r for r in rows if r["phase"] in ("rotate", "pour")]
    out = {"trial": trial, "gravity_scaling": scaling, "grasp_established": grasped, "fill_s": fill_s,
           "dropped": _truth_flag(rows, "true_dropped"), "crushed": _truth_flag(rows, "true_crushed"),
           "max_grasp_force_true_n": float(np.nanmax(fz_true)),
           "fz_start_n": float(_f([r for r in rows if r["phase"] == "fill"], "true_fz_sum_n")[0]),
           "fz_before_rotation_n": float(_f([r for r in rows if r["phase"] == "fill"], "true_fz_sum_n")[-1]),
           "fz_max_during_rotation_n": float(np.nanmax(_f(rot, "true_fz_sum_n"))) if rot else None,
           "fz_final_n": float(fz_true[-1]),
           "poured_out_g": 1000.0 * float(np.nanmax(_f(rows, "true_poured_out_kg"))),
           "slid_mm": float(np.nanmax(_f(rows, "true_slid_mm")))}
    out["passed"] = bool(grasped and not out["dropped"] and not out["crushed"])
    log.info("%s: dropped %s, crushed %s, Fz %.2f -> %.2f N, poured %.0f g", trial, out["dropped"],
             out["crushed"], out["fz_before_rotation_n"], out["fz_max_during_rotation_n"] or np.nan,
             out["poured_out_g"])
    return out


# ---- experiment 3 ------------------------------------------------------------------------------
def exp3_trial(rig: ExperimentRig, ticklog: TickLog, cfg: Exp3Config, gains: ControlGains, index: int,
               gain_law: str = "force_modulated") -> dict:
    import dataclasses

    trial = f"{'lead' if gain_law == 'force_modulated' else 'lead-constant-gain'}-{index + 1}"
    fresh_world(rig, ticklog, cfg.seed + index, "bar")
    establish_grasp(rig, ticklog, trial, gains, cfg.grasp)
    ticklog.set_context(trial, "grip")
    hand_ticks = grasp_to_force(rig, cfg.grasp_force_n)
    rig.loop.set_controller(HoldStep(hand_ticks))
    rig.experimenter.remove_support()  # the bar hangs in the hand: its weight is in the baseline
    settled_s = wait_until_steady(rig, ticklog, "fz_sum_n", cfg.settle_rate_n_per_s, cfg.settle_window_s,
                                  cfg.settle_timeout_s)
    if settled_s is None:
        log.warning("%s: the grip had not settled (|dFz/dt| >= %.2f N/s) after %.0f s; the baseline may"
                    " carry an offset", trial, cfg.settle_rate_n_per_s, cfg.settle_timeout_s)
    lf_cfg = dataclasses.replace(gains.leader_follower, gain_law=gain_law)
    follower = LeaderFollowerStep(LeaderFollower(lf_cfg))

    class FollowAndHold:  # the hand keeps its grip while the arm follows
        def step(self, inputs):
            cmd = follower.step(inputs)
            cmd.hand_position_ticks = hand_ticks
            return cmd

    ticklog.set_context(trial, "lead")
    rig.loop.set_controller(FollowAndHold())
    rig.wait(0.3)
    origin = rig.arm.tcp_pose()[:3].copy()
    rig.experimenter.start_leader(cfg.path_mm)
    rig.wait(cfg.timeout_s, until=lambda: rig.experimenter.truth().get("leader_released_s") is not None)
    released = rig.experimenter.truth().get("leader_released_s")
    t_release = rig.now()
    ticklog.set_context(trial, "released")
    rig.wait(cfg.after_release_s)
    rig.arm.stop()
    rows = ticklog.snapshot()
    truth = rig.experimenter.truth()
    lead = [r for r in rows if r["phase"] in ("lead", "released")]
    t = _f(lead, "time_s")
    pos = np.stack([_f(lead, "arm_x_m"), _f(lead, "arm_y_m"), _f(lead, "arm_z_m")], axis=1)
    speed = np.linalg.norm(np.stack([_f(lead, "arm_vx"), _f(lead, "arm_vy"), _f(lead, "arm_vz")], 1), axis=1)
    reached = truth.get("leader_reached") or []
    errors_mm = []
    for i, _t_reach in reached:
        target = origin + np.asarray(cfg.path_mm[i], float) / 1000.0
        errors_mm.append(float(np.min(np.linalg.norm(pos - target, axis=1)) * 1000.0))
    after = [r for r in rows if r["phase"] == "released"]
    pos_after = np.stack([_f(after, "arm_x_m"), _f(after, "arm_y_m"), _f(after, "arm_z_m")], 1)
    # drift while stationary: how far the arm moved during the leader's dwells (hands resting on the bar)
    dwell_drift = []
    for _i, t_reach in reached:
        sel = (t >= t_reach + 0.3) & (t <= t_reach + 1.2)
        if np.count_nonzero(sel) > 2:
            dwell_drift.append(m.drift_m(pos[sel]) * 1000.0)
    pred = {k: _f(lead, f"{k}_sum_n") for k in ("fx", "fy", "fz")}
    ft = {k: _f(lead, f"ft_{k}_n") for k in ("x", "y", "z")}
    base = {k: np.nanmedian(v[:10]) for k, v in pred.items()}
    out = {"trial": trial, "gain_law": gain_law, "grip_settled_s": settled_s,
           "waypoints_reached": len(reached), "waypoints": len(cfg.path_mm) - 1,
           "leader_released": released is not None,
           "waypoint_error_mm": m.summarise(errors_mm),
           "drift_while_stationary_mm": m.summarise(dwell_drift),
           "drift_after_release_mm": m.drift_m(pos_after) * 1000.0 if len(pos_after) > 1 else None,
           "stop_time_after_release_s": m.stop_time_s(t, speed, t_release) if released is not None else None,
           "force_mae_vs_ft_n": {"x": m.mean_abs_error(pred["fx"] - base["fx"], ft["x"]),
                                 "y": m.mean_abs_error(pred["fy"] - base["fy"], ft["y"])},
           "dropped": _truth_flag(rows, "true_dropped")}
    out["passed"] = bool(out["waypoints_reached"] == out["waypoints"] and out["leader_released"]
                         and not out["dropped"]
                         and (out["drift_while_stationary_mm"].get("max", 0.0) or 0.0) < 2.0)
    drift, stop = out["drift_while_stationary_mm"].get("max"), out["stop_time_after_release_s"]
    log.info("%s: %d/%d waypoints, drift %s mm, stop %s s", trial, out["waypoints_reached"], out["waypoints"],
             "-" if drift is None else f"{drift:.2f}", "-" if stop is None else f"{stop:.2f}")
    return out
