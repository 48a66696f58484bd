"""The paper's controllers as pure logic: arrays and dataclasses in, commands out; no clock, threads or I/O.

Every step takes its timestamp or dt explicitly, so the same code runs in the real-time loop, in
lock-step simulation and in tests.

- ``pid``: ``PID`` with a filtered derivative, output limits and anti-windup;
- ``grasp_frame``: ``GraspFrame`` (summed fingertip forces), ``ShearRate`` (50-sample dF in N/s);
- ``gravity``: ``gravity_angles`` and ``scale`` (Appendix B), rotations from UR poses;
- ``gentle``: ``GentleGrasp`` (two sequential P controllers on the mean SSIM);
- ``force_feedback``: ``ForceFeedback`` (experiment 1);
- ``gravity_scaled``: ``GravityScaledPair`` (experiment 2);
- ``leader_follower``: ``LeaderFollower`` (experiment 3);
- ``config``: ``ControlGains`` and ``load_gains`` (``configs/gains.yaml``, Appendix C).

Example:

>>> from control_pc.controllers import ForceFeedback, load_gains
>>> ff = ForceFeedback(load_gains().force_feedback, position_limits_ticks=(0, 19000))
>>> ff.config.pid.kp
110.0
"""

from control_pc.controllers.config import (
    DEFAULT_POSITION_LIMITS_TICKS,
    ControlGains,
    ForceFeedbackConfig,
    GentleGraspConfig,
    GravityScaledConfig,
    GripCeilingConfig,
    LeaderFollowerConfig,
    PIDGains,
    RateAllowanceConfig,
    SlipFloorConfig,
    default_gains_path,
    load_gains,
)
from control_pc.controllers.force_feedback import ForceFeedback, ForceFeedbackOutput
from control_pc.controllers.gentle import APPROACH, CONTACT, ESTABLISHED, GentleGrasp
from control_pc.controllers.grasp_frame import GraspFrame, GraspFrameTracker, ShearRate
from control_pc.controllers.gravity import (
    as_rotation,
    gravity_angles,
    rotate_about_grasp_z,
    rotation_from_rotvec,
    rotation_from_ur_pose,
    scale,
    upright_rotation,
)
from control_pc.controllers.gravity_scaled import GravityScaledOutput, GravityScaledPair
from control_pc.controllers.grip_ceiling import GripCeiling
from control_pc.controllers.leader_follower import (
    LeaderFollower,
    LeaderFollowerOutput,
    follow_velocity,
    velocity_to_base,
)
from control_pc.controllers.pid import PID

__all__ = [
    "APPROACH",
    "CONTACT",
    "DEFAULT_POSITION_LIMITS_TICKS",
    "ESTABLISHED",
    "PID",
    "ControlGains",
    "ForceFeedback",
    "ForceFeedbackConfig",
    "ForceFeedbackOutput",
    "GentleGrasp",
    "GentleGraspConfig",
    "GraspFrame",
    "GraspFrameTracker",
    "GravityScaledConfig",
    "GravityScaledOutput",
    "GravityScaledPair",
    "GripCeiling",
    "GripCeilingConfig",
    "LeaderFollower",
    "LeaderFollowerConfig",
    "LeaderFollowerOutput",
    "PIDGains",
    "ShearRate",
    "RateAllowanceConfig",
    "SlipFloorConfig",
    "as_rotation",
    "default_gains_path",
    "follow_velocity",
    "gravity_angles",
    "load_gains",
    "rotate_about_grasp_z",
    "rotation_from_rotvec",
    "rotation_from_ur_pose",
    "scale",
    "upright_rotation",
    "velocity_to_base",
]
