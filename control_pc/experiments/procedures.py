"""The trials of the paper's experiments, written once against an ``ExperimentRig`` (lock-step or
live) and the paper's procedures (Algorithms 1 and 2, Section "Experimental Methodology").

Each trial returns its metrics; the rows it recorded are in the tick log.
"""

from __future__ import annotations

import logging
import math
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


def _clock_offset_s(rows: list) -> float:
    """The loop's clock less the world's, from the ticks that logged both (0 where none did)."""
    d = [_num(r.get("time_s")) - _num(r.get("true_time_s")) for r in rows]
    d = [x for x in d if math.isfinite(x)]
    return float(np.median(d)) if d else 0.0


def _relative(row: dict, baseline_n) -> list:
    """A tick's summed grasp-frame forces (Fx, Fy, Fz) less the follower's baseline (nan if missing)."""
    return [_num(row.get(k)) - b for k, b in zip(("fx_sum_n", "fy_sum_n", "fz_sum_n"), baseline_n)]


def _max(rows: list, key: str) -> Optional[float]:
    """The largest finite value of ``key`` over the rows; None when there is none (the real rig
    logs no world truth)."""
    x = _f(rows, key)
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else None


def _or_nan(v: Optional[float]) -> float:
    return np.nan if v is None else float(v)


def _finite(v: float) -> Optional[float]:
    return float(v) if np.isfinite(v) else None


def _num(v) -> float:
    return np.nan if v is None or v == "" else float(v)


def verdict_text(passed: Optional[bool]) -> str:
    """How a trial's ``passed`` reads: passed, FAILED, or not judged (an outcome not known)."""
    return {True: "passed", False: "FAILED", None: "not judged"}[passed]


def outcome(rig: ExperimentRig, rows: list, trial: str, obj: str) -> dict:
    """What became of the object (``dropped``, ``crushed`` for the cup; ``dropped`` for the bar),
    each True, False or None (not known), and who said so: the simulated world's truth at the end of
    the trial's ticks, or on the real rig the person at the console."""
    if getattr(rig.experimenter, "has_truth", False):
        out = {"dropped": _truth_flag(rows, "true_dropped"), "judged_by": "world"}
        if obj == "cup":
            out["crushed"] = _truth_flag(rows, "true_crushed")
        return out
    judge = getattr(rig.experimenter, "judge", None)
    said = dict(judge(trial, obj)) if judge is not None else {}
    out = {"dropped": said.get("dropped"), "judged_by": "operator"}
    if obj == "cup":
        out["crushed"] = said.get("crushed")
    else:
        out["followed_path"] = said.get("followed_path")
    if all(v is None for k, v in out.items() if k != "judged_by"):
        out["judged_by"] = None  # no one answered
    return out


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
    rig.experimenter.add_rice(mass_g / 1000.0, duration)
    t_start = rig.now()  # on the real rig, once the person has pressed Enter and pours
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
        # the ramp's criterion: from the input's start to the trial's end
        "max_error_to_end_n_per_s": m.max_abs_between(t, dfy, t_start, t[-1]),
        "steady_state_error_within_paper": m.within_paper_steady_state(sse),
        "max_grasp_force_pred_n": float(np.nanmax(fz_pred)) if np.any(np.isfinite(fz_pred)) else None,
        "max_grasp_force_true_n": float(np.nanmax(fz_true)) if np.any(np.isfinite(fz_true)) else None,
        "crush_force_n": _max(rows, "true_crush_force_n"),
        "hand_rise_ticks": _rise(rows),
        **outcome(rig, rows, trial, "cup"),
        "slid_mm": _max(rows, "true_slid_mm"),
        "stale_ticks": sum(1 for r in rows if r.get("stale")),
    }
    ff = gains.force_feedback
    out.update(_true_shear_metrics(rows, t, t_start, t_end, ff.window_s, ff.rate))
    out["passed"] = m.exp1_passed(kind, bool(grasped), settle, out["max_error_to_end_n_per_s"],
                                  out["dropped"], out["crushed"])
    log.info("%s: settle %.2f s, max error %.3f N/s, max Fz %.2f N (crush %.1f), dropped %s, crushed %s: %s",
             trial, settle, out["max_error_to_end_n_per_s"], out["max_grasp_force_true_n"] or np.nan,
             out["crush_force_n"] or np.nan, out["dropped"], out["crushed"], verdict_text(out["passed"]))
    return out


def _true_shear_metrics(rows: list, t: np.ndarray, t_start: float, t_end: float, window_s: float,
                        rate_method: str = "difference") -> dict:
    """The same criteria on the world's true summed shear (simulated rigs; None on the real one): a
    fingertip model that reads only part of the shear shows a smaller error than the grasp has, and
    ``shear_read_over_true`` says how much of it the fingertips read while the rice went in."""
    true_fy = _f(rows, "true_fy_sum_n")
    if not np.any(np.isfinite(true_fy)):
        return {"settling_time_true_s": None, "max_error_during_input_true_n_per_s": None,
                "max_error_to_end_true_n_per_s": None, "shear_read_over_true": None}
    rate = m.backward_rate(t, true_fy, method=rate_method, window_s=window_s)
    return {"settling_time_true_s": m.settling_time_s(t, rate, t_end, 0.05),
            "max_error_during_input_true_n_per_s": m.max_abs_between(t, rate, t_start, t_end),
            "max_error_to_end_true_n_per_s": m.max_abs_between(t, rate, t_start, t[-1]),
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
            "crush_force_n": m.crush_force_at(_f(rows, "true_crush_force_n"), _f(rows, "true_crushed")),
            **outcome(rig, rows, name, "cup")}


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
    # the normal force: the world's true one in simulation, the fingertips' on the real rig
    fz_key = "true_fz_sum_n" if rig.experimenter.has_truth else "fz_sum_n"
    fz = _f(rows, fz_key)
    fill = _f([r for r in rows if r["phase"] == "fill"], fz_key)
    rot = [r for r in rows if r["phase"] in ("rotate", "pour")]
    poured_kg = _max(rows, "true_poured_out_kg")
    out = {"trial": trial, "gravity_scaling": scaling, "grasp_established": grasped, "fill_s": fill_s,
           **outcome(rig, rows, trial, "cup"), "normal_force_from": fz_key,
           "max_grasp_force_true_n": _max(rows, "true_fz_sum_n"),
           "crush_force_n": m.crush_force_at(_f(rows, "true_crush_force_n"), _f(rows, "true_crushed")),
           "fz_start_n": _finite(fill[0]) if fill.size else None,
           "fz_before_rotation_n": _finite(fill[-1]) if fill.size else None,
           "fz_max_during_rotation_n": _max(rot, fz_key),
           "fz_final_n": _finite(fz[-1]) if fz.size else None,
           "poured_out_g": 1000.0 * poured_kg if poured_kg is not None else None,
           "slid_mm": _max(rows, "true_slid_mm")}
    out["passed"] = m.verdict(bool(grasped), m.not_any(out["dropped"], out["crushed"]))
    log.info("%s: dropped %s, crushed %s, Fz %.2f -> %.2f N, poured %.0f g: %s", trial, out["dropped"],
             out["crushed"], _or_nan(out["fz_before_rotation_n"]), _or_nan(out["fz_max_during_rotation_n"]),
             _or_nan(out["poured_out_g"]), verdict_text(out["passed"]))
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
    threshold_n = cfg.release_threshold_n
    detector = m.ReleaseDetector(threshold_n, cfg.release_quiet_s, cfg.release_engage_s)
    fed = {"t": -np.inf}

    def let_go() -> bool:  # the sensed forces, relative to what the follower took as its baseline
        base = follower.controller.baseline_n
        if base is None:
            return False
        for r in ticklog.tail(120):  # 2 s at 60 Hz: more than a wait's poll ever leaves unread
            t = float(r["time_s"])
            if t <= fed["t"] or r.get("phase") != "lead":
                continue
            fed["t"] = t
            if detector.update(t, _relative(r, base)) is not None:
                return True
        return False

    rig.experimenter.start_leader(cfg.path_mm)
    rig.wait(cfg.timeout_s, until=let_go)
    released_s = detector.released_s
    if released_s is None:
        log.warning("%s: no release sensed in %.0f s (every grasp-frame force under %.2f N for %.1f s)",
                    trial, cfg.timeout_s, threshold_n, cfg.release_quiet_s)
    ticklog.set_context(trial, "released")
    rig.wait(cfg.after_release_s)
    rig.loop.set_controller(HoldStep(hand_ticks))  # the arm no longer follows while the trial is judged
    rig.arm.stop()
    rows = ticklog.snapshot()
    truth = rig.experimenter.truth()
    lead = [r for r in rows if r["phase"] in ("lead", "released")]
    t = _f(lead, "time_s")
    pos = np.stack([_f(lead, "arm_x_m"), _f(lead, "arm_y_m"), _f(lead, "arm_z_m")], axis=1)
    speed = np.linalg.norm(np.stack([_f(lead, "arm_vx"), _f(lead, "arm_vy"), _f(lead, "arm_vz")], 1), axis=1)
    if not np.any(np.isfinite(speed)):  # the real rig logs no velocity: from the poses
        speed = m.speed_from_positions(t, pos)
    # the world stamps the leader's times on its own clock; the ticks are on the loop's (the same in
    # lock-step, an offset apart in the embedded default): each tick logs both
    offset_s = _clock_offset_s(lead)
    reached = [(i, t_reach + offset_s) for i, t_reach in truth.get("leader_reached") or []]
    errors_mm = []
    for i, _t_reach in reached:
        target = origin + np.asarray(cfg.path_mm[i], float) / 1000.0
        errors_mm.append(float(np.min(np.linalg.norm(pos - target, axis=1)) * 1000.0))
    detected_s = fed["t"] if released_s is not None else None  # when the quiet had lasted release_quiet_s
    after = [r for r in rows if r["phase"] == "released"]
    pos_after = np.stack([_f(after, "arm_x_m"), _f(after, "arm_y_m"), _f(after, "arm_z_m")], 1)
    t_after = released_s if released_s is not None else np.inf
    # drift while stationary: how far the arm moved during the leader's dwells (hands resting on the bar)
    dwell_drift = []
    for _i, t_reach in reached:
        sel = (t >= t_reach + 0.3) & (t <= t_reach + 1.2)
        if np.count_nonzero(sel) > 2:
            dwell_drift.append(m.drift_m(pos[sel]) * 1000.0)
    # and wherever the sensed force was under the threshold (the follower commanded no motion)
    # before the release: the same measure from what the rig itself senses
    base = follower.controller.baseline_n
    rel = np.array([_relative(r, base) for r in lead]) if base is not None and lead else np.zeros((0, 3))
    unforced_drift = []
    for a, b in m.quiet_stretches(t, rel, threshold_n, 0.9) if len(rel) else []:
        sel = (t >= a + 0.3) & (t <= min(b, a + 1.2)) & (t < t_after)
        if np.count_nonzero(sel) > 2:
            unforced_drift.append(m.drift_m(pos[sel]) * 1000.0)
    pred = {k: _f(lead, f"{k}_sum_n") for k in ("fx", "fy", "fz")}
    ft = {k: _f(lead, f"ft_{k}_n") for k in ("x", "y", "z")}
    base_med = {k: np.nanmedian(v[:10]) for k, v in pred.items()}
    true_released_s = truth.get("leader_released_s")
    true_released_s = None if true_released_s is None else true_released_s + offset_s
    said = outcome(rig, rows, trial, "bar")
    out = {"trial": trial, "gain_law": gain_law, "grip_settled_s": settled_s,
           "waypoints_reached": len(reached) if rig.experimenter.has_truth else None,
           "waypoints": len(cfg.path_mm) - 1,
           "leader_released": released_s is not None,
           # the forces fell under the threshold for good (the leader's last push ended) and were
           # known to have (release_quiet_s later); the simulated leader lets go after a last rest
           "release_sensed_s": released_s, "release_detected_s": detected_s,
           "true_release_s": true_released_s,
           "waypoint_error_mm": m.summarise(errors_mm),
           "drift_while_stationary_mm": m.summarise(dwell_drift),
           "drift_while_unforced_mm": m.summarise(unforced_drift),
           "drift_after_release_mm": m.drift_m(pos_after) * 1000.0 if len(pos_after) > 1 else None,
           "stop_time_after_release_s": (m.stop_time_s(t, speed, released_s)
                                         if released_s is not None else None),
           "force_mae_vs_ft_n": {"x": m.mean_abs_error(pred["fx"] - base_med["fx"], ft["x"]),
                                 "y": m.mean_abs_error(pred["fy"] - base_med["fy"], ft["y"])},
           **said}
    if rig.experimenter.has_truth:
        followed = out["waypoints_reached"] == out["waypoints"]
        # a release detected before the leader let go is a rest mistaken for one: the trial ended early
        released = bool(detected_s is not None and true_released_s is not None
                        and detected_s >= true_released_s)
        drift = out["drift_while_stationary_mm"]
    else:
        followed, released = said.get("followed_path"), out["leader_released"]
        drift = out["drift_while_unforced_mm"]
    still = (drift["max"] < 2.0) if drift.get("n") else None  # no rest: not known
    out["passed"] = m.verdict(followed, released, m.not_any(out["dropped"]), still)
    log.info("%s: %s/%d waypoints, drift %s mm, release sensed at %s s (known at %s s, true %s s),"
             " stop %s s: %s", trial, out["waypoints_reached"], out["waypoints"], drift.get("max"),
             released_s, detected_s, true_released_s, out["stop_time_after_release_s"],
             verdict_text(out["passed"]))
    return out
