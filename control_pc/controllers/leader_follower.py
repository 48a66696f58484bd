"""Experiment 3's leader-follower: the grasp-frame force becomes a linear velocity of the arm.

Per axis ``v_i = sign_i * k_i(F_i) * F_i`` with the force-modulated gain ``k(F) = k0 |F| / F_max``, so
``v = k0 |F| F / F_max`` (the paper's ``F|F|`` term: small, noisy forces are diminished).

**SI scaling.** The paper gives ``k0 = 500, 500, 1500`` and ``F_max = 20, 20, 60`` N without units.
We read the velocity in mm/s (``velocity_unit_m_s = 0.001``), so ``v[m/s] = 0.001 k0 |F| F / F_max``.
All three axes then share one coefficient, 500/20 = 1500/60 = 25 mm/s per N^2:

====== ========= ==============================
|F|    speed     comment
====== ========= ==============================
0.2 N  1 mm/s    the paper's threshold of motion
1 N    25 mm/s
2 N    100 mm/s
3.16 N 250 mm/s  reaches ``max_speed_m_s``
5 N    625 mm/s  clamped to 250 mm/s
====== ========= ==============================

These are the speeds of a hand-guided arm (in m/s the 0.2 N threshold alone would give 1 m/s, in
cm/s 2 N would give 1 m/s); the norm of the velocity is clamped to ``max_speed_m_s`` (0.25 m/s by
default, a usual collaborative-robot speed), keeping its direction.

**Deadband.** An axis whose (relative) force magnitude is under ``deadband_n`` (0.2 N, "no motion
below 0.2 N") gives zero velocity; at and above it the law applies unchanged (it is not shifted).

**Baseline.** The grasp itself presses the fingertips on the object (a summed normal force of some
newtons), and the held object's weight loads the shear; neither is the leader's push. The forces
are therefore taken relative to a baseline captured on the first ``step`` after construction or
``reset`` (or passed to ``reset``): ``Fz`` always (the leader's push along z is the change from the
grasp's normal force), ``Fx``, ``Fy`` too unless ``subtract_shear_baseline`` is false. The arm only
translates in this task, so the weight's share of the shear stays constant.

A frame whose set of fingers changed (``GraspFrame.rebase_n``) moves the baseline by the step
the change makes, so a finger dropping out is not read as a push.

**Frames.** The velocity is in the grasp (wrist) frame; ``velocity_to_base`` rotates it into the
robot base frame for a ``speedL`` command. ``axis_signs`` flips an axis whose force the sensors read
opposite to the motion wanted (the sensors' Fy is positive along the grasp frame's -y, see
``gravity``).

Example:

>>> from control_pc.controllers.grasp_frame import GraspFrame
>>> from control_pc.controllers.leader_follower import LeaderFollower
>>> lf = LeaderFollower()
>>> lf.step(GraspFrame(0.0, 0.0, 4.0)).velocity_m_s  # the first step captures the baseline
(0.0, 0.0, 0.0)
>>> [round(v, 6) for v in lf.step(GraspFrame(1.0, -2.0, 4.1)).velocity_m_s]  # 25 mm/s, -100 mm/s, deadband
[0.025, -0.1, 0.0]
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from control_pc.controllers.config import LeaderFollowerConfig
from control_pc.controllers.grasp_frame import GraspFrame
from control_pc.controllers.gravity import Orientation, as_rotation


@dataclass(frozen=True)
class LeaderFollowerOutput:
    velocity_m_s: tuple[float, float, float]  # grasp frame, after the clamp
    force_n: tuple[float, float, float]  # the forces the law acted on (relative to the baseline)
    baseline_n: tuple[float, float, float]
    clamped: bool  # the speed was limited to max_speed_m_s


class LeaderFollower:
    """``step(frame) -> LeaderFollowerOutput``: a velocity in m/s in the grasp frame."""

    def __init__(self, config: Optional[LeaderFollowerConfig] = None) -> None:
        self.config = config or LeaderFollowerConfig()
        self.reset()

    def reset(self, baseline: Optional[GraspFrame] = None) -> None:
        """Forget the baseline (the next ``step`` captures one), or set it from ``baseline``."""
        self.baseline_n: Optional[tuple[float, float, float]] = None
        if baseline is not None:
            self.baseline_n = self._baseline_of(baseline)

    def _baseline_of(self, frame: GraspFrame) -> tuple[float, float, float]:
        shear = self.config.subtract_shear_baseline
        return (frame.fx_n if shear else 0.0, frame.fy_n if shear else 0.0, frame.fz_n)

    def step(self, frame: GraspFrame) -> LeaderFollowerOutput:
        forces = (float(frame.fx_n), float(frame.fy_n), float(frame.fz_n))
        if not all(math.isfinite(f) for f in forces):
            raise ValueError(f"forces must be finite, got {forces}")
        if self.baseline_n is None:
            self.baseline_n = self._baseline_of(frame)
        elif frame.rebase_n is not None:  # the fingers summed changed: so does what the grasp reads
            shear = self.config.subtract_shear_baseline
            dx, dy, dz = frame.rebase_n
            bx, by, bz = self.baseline_n
            self.baseline_n = (bx + dx if shear else bx, by + dy if shear else by, bz + dz)
        relative = tuple(f - b for f, b in zip(forces, self.baseline_n))
        velocity, clamped = follow_velocity(relative, self.config)
        return LeaderFollowerOutput(velocity, relative, self.baseline_n, clamped)


def follow_velocity(force_n: tuple[float, float, float],
                    config: LeaderFollowerConfig) -> tuple[tuple[float, float, float], bool]:
    """The law on given forces: ``(velocity_m_s, clamped)``, with the deadband and the speed clamp."""
    c = config
    velocity = np.zeros(3)
    for i, f in enumerate(force_n):
        if c.gain_law == "constant":  # baseline: a constant gain, equal to k(F) at 1 N
            velocity[i] = c.axis_signs[i] * c.k0[i] * f / c.f_max_n[i] * c.velocity_unit_m_s
            continue
        if abs(f) < c.deadband_n:
            continue
        velocity[i] = c.axis_signs[i] * c.k0[i] * abs(f) * f / c.f_max_n[i] * c.velocity_unit_m_s
    speed = float(np.linalg.norm(velocity))
    clamped = speed > c.max_speed_m_s
    if clamped:
        velocity *= c.max_speed_m_s / speed
    return (float(velocity[0]), float(velocity[1]), float(velocity[2])), clamped


def velocity_to_base(velocity_m_s, R_base_from_grasp: Orientation) -> np.ndarray:
    """Rotate a grasp-frame velocity into the base frame (``R_base_from_grasp``: Rotation, matrix, Euler)."""
    v = np.asarray(velocity_m_s, dtype=float)
    if v.shape != (3,):
        raise ValueError(f"a linear velocity has 3 components, got shape {v.shape}")
    return as_rotation(R_base_from_grasp).apply(v)
