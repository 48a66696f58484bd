"""microTac geometry: 217 pins on a 2.1 cm dome, their markers, and each sensor's manufacturing variation.

The pins sit in a centre pin and 8 rings of 6i pins (217 in all), wrapped onto the hemispherical
dome so that arc length equals planar distance (ring i at polar angle i p / R). With a pitch of
1.95 mm the outer ring sits at 85 degrees and the pins cover a cap of 2 pi R^2 (1 - cos 85deg) =
6.3 cm^2: 34 markers/cm^2 of skin, as the paper's "about 31" (217 pins over a 2.1 cm hemisphere,
6.9 cm^2).
The markers are the white tips of the pins, inside the skin; the fingerprint bumps stand over the
pins on the outer skin and lengthen the lever that turns skin shear into marker motion.

Example::

    design = MicroTacDesign()
    pins = pin_rings(design.n_rings, design.pitch_mm)     # (217, 2) planar, mm
    sensor = make_sensor_params("index")                  # this fingertip's variation, seeded
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass

import numpy as np

from microtac_farm import FINGERS


@dataclass(frozen=True)
class MicroTacDesign:
    """Nominal design values (mm, N) shared by all five fingertips."""

    dome_radius_mm: float = 10.5  # 2.1 cm dome
    n_rings: int = 8  # 1 + 3 n (n + 1) = 217 pins
    pitch_mm: float = 1.95
    pin_length_mm: float = 1.2  # markers sit this far inside the outer skin
    bump_height_mm: float = 0.4  # fingerprint bump over each pin
    marker_radius_mm: float = 0.38
    # camera inside the tip, on the dome's axis, looking out through the clear gel
    camera_distance_mm: float = 4.0  # behind the dome's base plane
    image_width: int = 1280
    image_height: int = 720
    focal_px_per_rad: float = 290.0  # equidistant (fisheye-like) lens: the dome spans the frame height
    # contact mechanics (see twin.contact)
    normal_stiffness_n_per_mm15: float = 1.5  # Fz = k z^1.5: z = 4 mm -> 12 N
    tangential_stiffness_n_per_mm: float = 1.7  # at z = 2 mm; grows with the contact radius
    friction_coefficient: float = 1.0
    # skin kinematics
    radial_push: float = 0.08  # outward marker push at the patch edge, per mm of contact radius
    inward_follow: float = 0.55  # fraction of the skin's push (along the surface normal) the marker follows
    shear_gain: float = 0.8  # marker / skin tangential displacement (bumps lengthen the lever)


@dataclass(frozen=True)
class SensorParams:
    """One fingertip: the design plus its manufacturing variation, all fixed by ``seed``."""

    name: str
    seed: int
    design: MicroTacDesign
    pin_offsets_mm: np.ndarray  # (217, 2) planar jitter of each pin
    marker_scale: float  # marker size
    marker_size_jitter: np.ndarray  # (217,) per-marker size factor
    camera_offset_px: tuple[float, float]  # principal point offset from the image centre
    camera_rotation_deg: float  # about the optical axis
    focal_scale: float
    stiffness_scale: float  # skin stiffness (normal and tangential)
    friction_scale: float
    skin_level: float  # grey level of the dark skin
    marker_level: float  # grey level of the white markers
    light_gradient: tuple[float, float]  # grey levels per unit image coordinate (x, y)
    vignetting: float  # fractional darkening at the dome's rim

    @property
    def n_pins(self) -> int:
        return self.pin_offsets_mm.shape[0]

    def summary(self) -> dict:
        """Plain-typed description (for dataset metadata and reports)."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                out[f.name] = {"std": float(v.std()), "shape": list(v.shape)}
            elif dataclasses.is_dataclass(v):
                out[f.name] = dataclasses.asdict(v)
            else:
                out[f.name] = list(v) if isinstance(v, tuple) else v
        return out


def pin_rings(n_rings: int, pitch_mm: float) -> np.ndarray:
    """Centre pin plus ``n_rings`` rings of 6i pins at radius i * pitch: (1 + 3 n (n+1), 2) planar mm.

    Ring i's pins are 2 pi i p / 6i = 1.05 p apart, so the spacing is even over the whole dome; each
    ring is turned by half a step against the last, as the printed pins are staggered."""
    points = [np.zeros((1, 2))]
    for i in range(1, n_rings + 1):
        angles = (np.arange(6 * i) + 0.5 * (i % 2)) * (2 * np.pi / (6 * i))
        points.append(i * pitch_mm * np.stack([np.cos(angles), np.sin(angles)], axis=1))
    return np.concatenate(points)


def lattice_to_dome(planar_mm: np.ndarray, radius_mm: float) -> np.ndarray:
    """Wrap planar lattice points onto a sphere of ``radius_mm`` (arc length = planar distance);
    returns unit directions (N, 3), z along the sensor axis (the dome's apex is +z)."""
    r = np.linalg.norm(planar_mm, axis=1)
    theta = r / radius_mm
    phi = np.arctan2(planar_mm[:, 1], planar_mm[:, 0])
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)


def _seed_for(name: str, seed: int) -> int:
    return (zlib.crc32(name.encode()) ^ (seed * 0x9E3779B1)) & 0xFFFFFFFF


def make_sensor_params(name: str, seed: int = 0, design: MicroTacDesign = MicroTacDesign(),
                       variation: float = 1.0) -> SensorParams:
    """A fingertip's variation, the same for the same ``name`` and ``seed``.

    ``variation`` scales every deviation from the design (0 gives the nominal sensor). The sizes
    are those of hand-assembled sensors: a camera placed to about 15 px and 3 degrees, 10% in
    marker size and skin stiffness, pins printed to about 0.05 mm.
    """
    rng = np.random.default_rng(_seed_for(name, seed))
    n = 1 + 3 * design.n_rings * (design.n_rings + 1)
    v = variation
    return SensorParams(
        name=name,
        seed=seed,
        design=design,
        pin_offsets_mm=rng.normal(0.0, 0.05 * v, size=(n, 2)),
        marker_scale=float(1.0 + v * rng.uniform(-0.1, 0.1)),
        marker_size_jitter=1.0 + rng.normal(0.0, 0.04 * v, size=n),
        camera_offset_px=(float(v * rng.uniform(-15, 15)), float(v * rng.uniform(-12, 12))),
        camera_rotation_deg=float(v * rng.uniform(-3.0, 3.0)),
        focal_scale=float(1.0 + v * rng.uniform(-0.03, 0.03)),
        stiffness_scale=float(1.0 + v * rng.uniform(-0.1, 0.1)),
        friction_scale=float(1.0 + v * rng.uniform(-0.08, 0.08)),
        skin_level=float(32 + v * rng.uniform(-6, 6)),
        marker_level=float(225 + v * rng.uniform(-15, 15)),
        light_gradient=(float(v * rng.uniform(-12, 12)), float(v * rng.uniform(-12, 12))),
        vignetting=float(0.25 + v * rng.uniform(-0.08, 0.08)),
    )


def farm_sensor_params(seed: int = 0) -> dict[str, SensorParams]:
    """The five fingertips of the hand."""
    return {f: make_sensor_params(f, seed) for f in FINGERS}
