"""The paper's controllers as control-loop steps: readings in, a ``Command`` out.

The controllers (``control_pc.controllers``) are pure; these adapters only turn the tick's
readings into their inputs (mean SSIM, the grasp frame, the arm's orientation) and their outputs
into commands and a record for the tick log.

Example::

    gains = load_gains()
    loop.set_controller(GentleGraspStep(GentleGrasp(gains.gentle, hand.limits_ticks)))
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from control_pc.control.loop import Command, TickInputs
from control_pc.controllers import (
    ForceFeedback,
    GentleGrasp,
    GraspFrame,
    GraspFrameTracker,
    GravityScaledPair,
    LeaderFollower,
)
from control_pc.controllers.gravity import rotation_from_ur_pose
from control_pc.controllers.leader_follower import velocity_to_base


def grasp_frame(inputs: TickInputs, tracker: Optional[GraspFrameTracker] = None) -> GraspFrame:
    """The tick's grasp frame from the fresh fingertips, scaled to five; with ``tracker`` (kept
    from tick to tick by a controller that holds a history) it also says how much a change of
    fingers stepped it."""
    forces = {f: r.forces_n for f, r in inputs.readings.items()}
    if tracker is not None:
        return tracker.form(forces)
    return GraspFrame.from_fingers(forces, len(inputs.fingers_expected))


class _Tracked:
    """A step whose controller keeps a history of grasp frames: one tracker, from tick to tick."""

    frames: Optional[GraspFrameTracker] = None

    def _tracker(self, inputs: TickInputs) -> GraspFrameTracker:
        if self.frames is None:
            self.frames = GraspFrameTracker(len(inputs.fingers_expected))
        return self.frames


def mean_ssim(inputs: TickInputs) -> float:
    value = _ssim_or_none(inputs)
    if value is None:
        missing = sorted(f for f, r in inputs.readings.items() if r.ssim is None)
        raise ValueError(f"no SSIM from {missing}: those nodes have no reference frame")
    return value


def _ssim_or_none(inputs: TickInputs) -> Optional[float]:
    values = [r.ssim for r in inputs.readings.values()]
    return None if any(v is None for v in values) else float(np.mean(values))


def _frame_record(frame: GraspFrame) -> dict:
    return {"fx_sum_n": frame.fx_n, "fy_sum_n": frame.fy_n, "fz_sum_n": frame.fz_n,
            "fingers_used": "+".join(frame.fingers), "grasp_scale": frame.scale,
            "rebased": frame.rebase_n is not None}


class GentleGraspStep:
    def __init__(self, controller: GentleGrasp):
        self.controller = controller

    def step(self, inputs: TickInputs) -> Command:
        ssim = mean_ssim(inputs)
        target = self.controller.step(ssim, inputs.hand_position_ticks)
        return Command(hand_position_ticks=target, done=self.controller.established,
                       record={"controller": "gentle", "state": self.controller.state, "ssim_mean": ssim})


class ForceFeedbackStep(_Tracked):
    """Experiment 1; the hand's command starts from where the gentle grasp left it."""

    def __init__(self, controller: ForceFeedback):
        self.controller = controller

    def step(self, inputs: TickInputs) -> Command:
        frame = grasp_frame(inputs, self._tracker(inputs))
        out = self.controller.step(inputs.time_s, frame, inputs.hand_position_ticks)
        return Command(hand_position_ticks=out.position_ticks if out.ready else None,
                       record={"controller": "force_feedback", "ssim_mean": _ssim_or_none(inputs),
                               **_frame_record(frame), "delta_fx_n_per_s": out.delta_fx_n_per_s,
                               "delta_fy_n_per_s": out.delta_fy_n_per_s, "u": out.u})


class GravityScaledStep(_Tracked):
    """Experiment 2: the arm's pose gives the grasp frame's orientation (rotation vector)."""

    def __init__(self, controller: GravityScaledPair, R_wrist_from_grasp=None):
        self.controller = controller
        self.R_wrist_from_grasp = R_wrist_from_grasp

    def step(self, inputs: TickInputs) -> Command:
        frame = grasp_frame(inputs, self._tracker(inputs))
        orientation = rotation_from_ur_pose(inputs.arm_pose, self.R_wrist_from_grasp)
        out = self.controller.step(inputs.time_s, frame, orientation, inputs.hand_position_ticks)
        return Command(hand_position_ticks=out.position_ticks if out.ready else None,
                       record={"controller": "gravity_scaled", "ssim_mean": _ssim_or_none(inputs),
                               **_frame_record(frame), "delta_fx_n_per_s": out.delta_fx_n_per_s,
                               "delta_fy_n_per_s": out.delta_fy_n_per_s, "u_x": out.u_x, "u_y": out.u_y,
                               "theta_x_deg": float(np.degrees(out.theta_x_rad)),
                               "theta_y_deg": float(np.degrees(out.theta_y_rad)), "u": out.u})


class LeaderFollowerStep(_Tracked):
    """Experiment 3: the grasp-frame force becomes a ``speedL`` velocity in the base frame."""

    def __init__(self, controller: LeaderFollower, R_wrist_from_grasp=None):
        self.controller = controller
        self.R_wrist_from_grasp = R_wrist_from_grasp

    def step(self, inputs: TickInputs) -> Command:
        frame = grasp_frame(inputs, self._tracker(inputs))
        out = self.controller.step(frame)
        rotation = rotation_from_ur_pose(inputs.arm_pose, self.R_wrist_from_grasp)
        v_base = velocity_to_base(out.velocity_m_s, rotation)
        return Command(arm_velocity=np.concatenate([v_base, np.zeros(3)]),
                       record={"controller": "leader_follower", **_frame_record(frame),
                               "force_rel_n": list(out.force_n), "v_grasp_m_s": list(out.velocity_m_s),
                               "v_base_m_s": [float(v) for v in v_base], "clamped": out.clamped})


class HoldStep:
    """A constant hand position (the paper's constant-grasp baseline), recording what the sensors read."""

    def __init__(self, position_ticks: Optional[float] = None):
        self.position_ticks = position_ticks

    def step(self, inputs: TickInputs) -> Command:
        if self.position_ticks is None:
            self.position_ticks = float(inputs.hand_position_ticks)
        frame = grasp_frame(inputs) if all(r.has_predictions for r in inputs.readings.values()) else None
        return Command(hand_position_ticks=self.position_ticks,
                       record={"controller": "hold", **(_frame_record(frame) if frame else {})})
