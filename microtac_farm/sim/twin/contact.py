"""Contact mechanics of the microTac dome against a flat surface: forces and the skin's displacement.

A flat surface tilted by (alpha, beta) presses the dome (radius R) to depth z along its normal, then
shears tangentially by (x, y). Pure functions of arrays and dataclasses; units mm and N.

Normal (Hertz-like, sphere on flat): contact radius a = sqrt(R z), Fz = k_n z^1.5 (k_n = 1.5 N/mm^1.5
gives 12 N at 4 mm). Tangential (Mindlin-Cattaneo under Coulomb friction mu): the initial stiffness
k_t grows with the contact radius, k_t = k_t2 sqrt(z / 2 mm); for a shear s below the slip distance
s* = 1.5 mu Fz / k_t the force is T = mu Fz (1 - (1 - s/s*)^1.5) and a central stick zone of radius
c = a (1 - T / (mu Fz))^(1/3) survives (partial slip); past s* the contact slides (gross slip),
T = mu Fz and the skin's elastic shear stays at s*. The force label after a slip is that post-slip
force, as in the paper.

The skin's displacement field, per pin:
- indentation pushes markers outward from the patch centre with the Hertz surface radial profile
  and pushes them inward (towards the camera) with the Hertz normal profile;
- tilt moves the patch off-centre, since the patch centres where the dome's normal meets the
  surface's;
- shear drags the stick zone by the elastic shear, less in the slip annulus, decaying outside.

Example::

    c = solve_contact(ContactPose(z_mm=2.0, x_mm=1.0), ContactParams())
    c.fz_n, c.fx_n, c.slipping
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ContactPose:
    """The surface's pose against the sensor (the paper's labels): depth, tilt, tangential shear."""

    z_mm: float = 0.0
    alpha_deg: float = 0.0
    beta_deg: float = 0.0
    x_mm: float = 0.0
    y_mm: float = 0.0


@dataclass(frozen=True)
class ContactParams:
    radius_mm: float = 10.5
    normal_stiffness_n_per_mm15: float = 1.5
    tangential_stiffness_n_per_mm: float = 1.7  # at z = 2 mm
    friction_coefficient: float = 1.0


@dataclass(frozen=True)
class Contact:
    """The solved contact. Forces are in the surface's frame (as the FT sensor under it reads)."""

    pose: ContactPose
    normal_axis: np.ndarray  # unit vector from the dome's centre to the patch centre (sensor frame)
    rotation: np.ndarray  # 3x3, surface frame -> sensor frame
    depth_mm: float
    radius_mm: float  # contact radius a
    stick_radius_mm: float  # c (a when fully stuck, 0 when sliding)
    elastic_shear_mm: np.ndarray  # (2,) the skin's tangential displacement at the patch centre
    slip_mm: float  # how far the surface slid over the skin
    fx_n: float
    fy_n: float
    fz_n: float

    @property
    def in_contact(self) -> bool:
        return self.depth_mm > 0

    @property
    def slipping(self) -> bool:
        return self.slip_mm > 0

    @property
    def forces_n(self) -> np.ndarray:
        return np.array([self.fx_n, self.fy_n, self.fz_n])


def surface_rotation(alpha_deg: float, beta_deg: float) -> np.ndarray:
    """Surface frame -> sensor frame: rotation about x by alpha, then about y by beta (fixed axes,
    ``Ry(beta) @ Rx(alpha)``; scipy's ``Rotation.from_euler("xy", ...)``, without scipy on a node).

    >>> np.allclose(surface_rotation(90.0, 0.0) @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    True
    """
    a, b = np.radians(alpha_deg), np.radians(beta_deg)
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    ry = np.array([[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]])
    return ry @ rx


def normal_force_n(z_mm: float, params: ContactParams) -> float:
    return params.normal_stiffness_n_per_mm15 * max(z_mm, 0.0) ** 1.5


def tangential_stiffness_n_per_mm(z_mm: float, params: ContactParams) -> float:
    return params.tangential_stiffness_n_per_mm * np.sqrt(max(z_mm, 0.0) / 2.0)


def solve_contact(pose: ContactPose, params: ContactParams) -> Contact:
    rot = surface_rotation(pose.alpha_deg, pose.beta_deg)
    axis = rot @ np.array([0.0, 0.0, 1.0])
    z = max(pose.z_mm, 0.0)
    shear = np.array([pose.x_mm, pose.y_mm], dtype=float)
    if z <= 0:
        return Contact(pose, axis, rot, 0.0, 0.0, 0.0, np.zeros(2), float(np.linalg.norm(shear)),
                       0.0, 0.0, 0.0)
    a = float(np.sqrt(params.radius_mm * z))
    fz = normal_force_n(z, params)
    kt = tangential_stiffness_n_per_mm(z, params)
    mu_n = params.friction_coefficient * fz
    s = float(np.linalg.norm(shear))
    direction = shear / s if s > 0 else np.zeros(2)
    s_star = 1.5 * mu_n / kt
    if s < s_star:
        t = mu_n * (1.0 - (1.0 - s / s_star) ** 1.5)
        c = a * (1.0 - t / mu_n) ** (1.0 / 3.0)
        elastic, slip = s, 0.0
    else:
        t, c, elastic, slip = mu_n, 0.0, s_star, s - s_star
    fx, fy = t * direction
    return Contact(pose, axis, rot, z, a, float(c), elastic * direction, float(slip),
                   float(fx), float(fy), float(fz))


def contact_to_dict(contact: Contact) -> dict:
    """A solved contact in plain types (floats and lists), for the wire; ``contact_from_dict``
    rebuilds it exactly, without solving it again."""
    pose = contact.pose
    return {"z_mm": float(pose.z_mm), "alpha_deg": float(pose.alpha_deg), "beta_deg": float(pose.beta_deg),
            "x_mm": float(pose.x_mm), "y_mm": float(pose.y_mm),
            "normal_axis": [float(v) for v in contact.normal_axis],
            "rotation": [[float(v) for v in row] for row in contact.rotation],
            "depth_mm": float(contact.depth_mm), "radius_mm": float(contact.radius_mm),
            "stick_radius_mm": float(contact.stick_radius_mm),
            "elastic_shear_mm": [float(v) for v in contact.elastic_shear_mm],
            "slip_mm": float(contact.slip_mm),
            "fx_n": float(contact.fx_n), "fy_n": float(contact.fy_n), "fz_n": float(contact.fz_n)}


def contact_from_dict(state: dict) -> Contact:
    """The ``Contact`` that ``contact_to_dict`` wrote (extra keys, such as a time, are ignored)."""
    pose = ContactPose(z_mm=state["z_mm"], alpha_deg=state["alpha_deg"], beta_deg=state["beta_deg"],
                       x_mm=state["x_mm"], y_mm=state["y_mm"])
    return Contact(pose, np.asarray(state["normal_axis"], float), np.asarray(state["rotation"], float),
                   float(state["depth_mm"]), float(state["radius_mm"]), float(state["stick_radius_mm"]),
                   np.asarray(state["elastic_shear_mm"], float), float(state["slip_mm"]),
                   float(state["fx_n"]), float(state["fy_n"]), float(state["fz_n"]))


def hertz_profiles(rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised Hertz surface displacements at rho = r / a: (radial shape, normal shape).

    radial: [1 - (1 - rho^2)^1.5] / rho inside, 1 / rho outside (peak 1 at the patch edge);
    normal: w / z = 1 - rho^2 / 2 inside, ((2 - rho^2) asin(1/rho) + sqrt(rho^2 - 1)) / pi outside.
    """
    rho = np.maximum(rho, 1e-9)
    inside = rho <= 1.0
    radial = np.where(inside, (1.0 - np.clip(1.0 - rho**2, 0, None) ** 1.5) / rho, 1.0 / rho)
    r_out = np.maximum(rho, 1.0)
    outside_w = ((2.0 - r_out**2) * np.arcsin(1.0 / r_out) + np.sqrt(r_out**2 - 1.0)) / np.pi
    normal = np.where(inside, 1.0 - 0.5 * rho**2, outside_w)
    return radial, normal


def hertz_normal_slope(rho: np.ndarray) -> np.ndarray:
    """d(w / z) / d(r / a) of the Hertz normal profile: -rho inside, and outside
    (2 / pi) (sqrt(rho^2 - 1) / rho - rho asin(1 / rho)); -1 at the patch edge from both sides."""
    rho = np.maximum(rho, 1e-9)
    r_out = np.maximum(rho, 1.0)
    outside = (2.0 / np.pi) * (np.sqrt(r_out**2 - 1.0) / r_out - r_out * np.arcsin(1.0 / r_out))
    return np.where(rho <= 1.0, -rho, outside)


def rim_taper(directions: np.ndarray, width_rad: float = 0.5) -> np.ndarray:
    """1 over most of the dome, falling to 0 at its base, where the skin is clamped to the tip body."""
    polar = np.arccos(np.clip(directions[:, 2], -1.0, 1.0))
    return np.clip((np.pi / 2 - polar) / width_rad, 0.0, 1.0)


def _patch_coordinates(directions: np.ndarray, contact: Contact, dome_radius_mm: float):
    """Each pin's distance from the contact axis (in the surface's plane) and the outward direction."""
    radius = directions * dome_radius_mm
    along = radius @ contact.normal_axis
    offset = radius - along[:, None] * contact.normal_axis[None, :]
    r = np.linalg.norm(offset, axis=1)
    return r, offset / np.maximum(r, 1e-9)[:, None]


def skin_displacement(directions: np.ndarray, contact: Contact, dome_radius_mm: float = 10.5,
                      radial_push: float = 0.08) -> tuple[np.ndarray, np.ndarray]:
    """Displacement of the skin at each pin (unit ``directions`` (N, 3) on the dome).

    Returns ``(tangential (N, 3) mm, normal (N,) mm)``: the in-surface part (outward push and shear,
    tangent to the dome, tapered to zero at the clamped base) and the depth the skin is pushed in,
    along the surface's normal. Zero without contact.
    """
    n = directions.shape[0]
    if not contact.in_contact:
        return np.zeros((n, 3)), np.zeros(n)
    r, outward = _patch_coordinates(directions, contact, dome_radius_mm)
    a = contact.radius_mm
    radial_shape, normal_shape = hertz_profiles(r / a)
    tangential = (radial_push * a * radial_shape)[:, None] * outward
    # shear: full in the stick zone, falling off through the slip annulus, decaying outside
    c = contact.stick_radius_mm
    inside_slip = 1.0 - 0.15 * np.clip((r - c) / max(a - c, 1e-9), 0.0, 1.0)
    shear_shape = np.where(r <= a, np.where(r <= c, 1.0, inside_slip), 0.85 * a / np.maximum(r, a))
    shear3 = contact.rotation @ np.array([*contact.elastic_shear_mm, 0.0])
    tangential = tangential + shear_shape[:, None] * shear3[None, :]
    # keep it tangent to the dome at each pin, and clamped at the base
    tangential -= (tangential * directions).sum(axis=1, keepdims=True) * directions
    return tangential * rim_taper(directions)[:, None], contact.depth_mm * normal_shape


def marker_displacement(directions: np.ndarray, contact: Contact, dome_radius_mm: float = 10.5,
                        radial_push: float = 0.08, lever_mm: float = 1.6, follow: float = 0.55,
                        shear_gain: float = 1.0) -> np.ndarray:
    """How far each marker (the tip of a pin, inside the skin) moves: (N, 3) mm.

    The tip follows the skin: its in-surface motion (``shear_gain`` times), and the push along the
    surface's normal (``follow`` of it; a tilted surface so pushes the skin sideways too). The pin is a
    cantilever standing on the skin: where the indented skin slopes, the pin turns with it and swings
    its tip outward by ``lever_mm`` sin(slope) (pin plus fingerprint bump).
    """
    n = directions.shape[0]
    if not contact.in_contact:
        return np.zeros((n, 3))
    tangential, w = skin_displacement(directions, contact, dome_radius_mm, radial_push)
    r, outward = _patch_coordinates(directions, contact, dome_radius_mm)
    slope = -(contact.depth_mm / contact.radius_mm) * hertz_normal_slope(r / contact.radius_mm)
    swing = lever_mm * np.sin(np.arctan(slope))
    swing_dir = outward - (outward * directions).sum(axis=1, keepdims=True) * directions
    swing_dir /= np.maximum(np.linalg.norm(swing_dir, axis=1, keepdims=True), 1e-9)
    return (shear_gain * tangential
            - (follow * w)[:, None] * contact.normal_axis[None, :]
            + (swing * rim_taper(directions))[:, None] * swing_dir)
