"""Angles between gravity and the grasp frame's shear axes, and the paper's scaling S = 1 - 2 theta / pi.

The grasp frame's orientation in the robot base frame is ``R = Rz(gamma) Ry(beta) Rx(alpha)`` (static
XYZ Euler angles; scipy's lower-case ``"xyz"`` is extrinsic, i.e. static). The shear axes compared with
gravity ``g = (0, 0, -1)`` are ``x' = R (1, 0, 0)`` and ``y' = R (0, -1, 0)``: a positive Fy reading is
a pull along the grasp frame's -y, which points down when the hand is upright (thumb up, palm in the
base xz-plane, ``alpha = 90 deg``), so the weight of the held object raises Fy.

- upright: ``theta_x = 90 deg, theta_y = 0`` so ``S_x = 0, S_y = 1``;
- on its side (upright, then -90 deg about the grasp frame's own z): ``theta_x = 0, theta_y = 90 deg``;
- upside down (180 deg about the grasp z): ``theta_y = 180 deg``, ``S_y = -1``;
- the pour of Experiment 2 turns the hand about the **grasp frame's z axis** (``R_upright * Rz(phi)``,
  a rotation in the grasp frame, see ``rotate_about_grasp_z``). Its sign is chosen so that theta_x
  decreases and theta_y increases as the paper's results describe: ``phi = -120 deg`` gives
  ``theta_x = 30 deg, theta_y = 120 deg``. (About the base frame this is +120 deg about +y_G.)

The UR controller reports a TCP pose as (x, y, z, rx, ry, rz) with an axis-angle rotation vector;
``rotation_from_ur_pose`` turns it into the grasp frame's rotation (the paper takes the grasp frame
to have the wrist frame's orientation, so the default wrist-to-grasp rotation is the identity).

Example:

>>> import numpy as np
>>> from control_pc.controllers.gravity import gravity_angles, scale, upright_rotation
>>> theta_x, theta_y = gravity_angles([np.pi / 2, 0.0, 0.0])  # (alpha, beta, gamma), radians
>>> round(float(np.degrees(theta_x)), 6), round(float(np.degrees(theta_y)), 6)
(90.0, 0.0)
>>> round(scale(theta_x), 6), round(scale(theta_y), 6)
(0.0, 1.0)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Optional, Union

import numpy as np
from scipy.spatial.transform import Rotation

GRAVITY = np.array([0.0, 0.0, -1.0])
X_AXIS = np.array([1.0, 0.0, 0.0])  # the grasp frame's Fx direction
Y_AXIS = np.array([0.0, -1.0, 0.0])  # the grasp frame's Fy direction (see the module docstring)

Orientation = Union[Rotation, Sequence[float], np.ndarray]


def as_rotation(orientation: Orientation) -> Rotation:
    """A ``Rotation`` from a Rotation, a 3x3 matrix, or static XYZ Euler ``(alpha, beta, gamma)`` in rad.

    A rotation *vector* is also three numbers: pass it through ``rotation_from_rotvec`` first.
    """
    if isinstance(orientation, Rotation):
        return orientation
    array = np.asarray(orientation, dtype=float)
    if array.shape == (3, 3):
        return Rotation.from_matrix(array)
    if array.shape == (3,):
        return Rotation.from_euler("xyz", array)
    raise ValueError(
        f"expected a Rotation, a 3x3 matrix or 3 static XYZ Euler angles, not shape {array.shape}")


def gravity_angles(orientation: Orientation) -> tuple[float, float]:
    """``(theta_x_rad, theta_y_rad)``, in [0, pi]: angles between gravity and the grasp frame's x', y'."""
    rotation = as_rotation(orientation)
    return _angle(rotation.apply(X_AXIS), GRAVITY), _angle(rotation.apply(Y_AXIS), GRAVITY)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    cosine = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.acos(min(1.0, max(-1.0, cosine)))


def scale(theta_rad: float) -> float:
    """The paper's scaling ``1 - 2 theta / pi`` (Appendix B): 1 along gravity, 0 across it, -1 against it."""
    return 1.0 - 2.0 * float(theta_rad) / math.pi


def rotation_from_rotvec(rotvec: Sequence[float]) -> Rotation:
    """A rotation from an axis-angle rotation vector (radians), as the UR controller reports it."""
    array = np.asarray(rotvec, dtype=float)
    if array.shape != (3,):
        raise ValueError(f"a rotation vector has 3 components, got shape {array.shape}")
    return Rotation.from_rotvec(array)


def rotation_from_ur_pose(pose: Sequence[float], R_wrist_from_grasp: Optional[Rotation] = None) -> Rotation:
    """``R_base_from_grasp`` from a UR TCP pose ``(x, y, z, rx, ry, rz)`` (metres, rotation vector in rad)."""
    array = np.asarray(pose, dtype=float)
    if array.shape != (6,):
        raise ValueError(f"a UR pose has 6 components (x, y, z, rx, ry, rz), got shape {array.shape}")
    R_base_from_wrist = rotation_from_rotvec(array[3:])
    return R_base_from_wrist if R_wrist_from_grasp is None else R_base_from_wrist * R_wrist_from_grasp


def upright_rotation() -> Rotation:
    """The grasp frame at the paper's starting pose: thumb up, palm in the base xz-plane (alpha = 90 deg)."""
    return Rotation.from_euler("xyz", [math.pi / 2, 0.0, 0.0])


def rotate_about_grasp_z(orientation: Orientation, angle_rad: float) -> Rotation:
    """The grasp frame turned by ``angle_rad`` about its own z axis, ``R * Rz(angle)`` (pour: negative)."""
    return as_rotation(orientation) * Rotation.from_euler("z", angle_rad)
