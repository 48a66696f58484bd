"""A simulated microTac: its pins, its camera and its contact model, rendering 1280x720 frames.

``TwinSensor.observe(pose)`` solves the contact, moves the markers with the skin and renders what the
internal camera sees: white markers on the dark skin, lit unevenly, with the sensor's own camera
placement and marker sizes. The forces it returns are the ones the frame was rendered from.

Example::

    twin = TwinSensor(make_sensor_params("index"))
    frame, contact = twin.observe(ContactPose(z_mm=2.0, x_mm=0.5))
    frame.shape, contact.fz_n          # (720, 1280), 4.2
"""

from __future__ import annotations

import zlib
from typing import Optional

import cv2
import numpy as np

from microtac_farm.sim.twin.contact import (
    Contact,
    ContactParams,
    ContactPose,
    marker_displacement,
    solve_contact,
)
from microtac_farm.sim.twin.geometry import SensorParams, lattice_to_dome, make_sensor_params, pin_rings

_SHIFT = 4  # cv2 drawing with 1/16 px precision: sub-pixel marker motion survives down-sampling
_ONE = 1 << _SHIFT
_NEIGHBOUR_SPAN = 100  # px: markers farther apart on the undeformed dome are not checked against each other


class CameraNoise:
    """A camera's per-frame noise: white, ``std`` grey levels, never the same twice.

    Drawing a new field for every frame costs more than rendering the frame, so ``fields`` fields
    are drawn once, ``margin_px`` larger than the image, and each frame takes a window of one at a
    random offset. (Cycling whole fields in turn repeats the noise every ``fields`` frames, and a
    shear rate taken over a multiple of that many frames then differences it away exactly: a
    controller tuned on such a camera sees less noise than any real one gives it.)

    ``next()`` walks the seed's own stream; ``at(index)`` is the noise of frame ``index`` whatever
    order the frames are read in. Both are deterministic under ``seed``.
    """

    def __init__(self, shape: tuple[int, int], std: float, seed, fields: int = 8,
                 margin_px: int = 64) -> None:
        self.shape, self.margin_px = (int(shape[0]), int(shape[1])), int(margin_px)
        self._seed = list(np.atleast_1d(seed).astype(np.int64))
        rng = np.random.default_rng(self._seed)
        h, w = self.shape
        # each field is kept as its uint8 positive and negative parts (add_* adds one and subtracts
        # the other); the int16 field itself only where the parts cannot hold it (|value| > 255)
        self._fields: list = []
        self._parts: list = []
        for _ in range(max(1, int(fields)) if std > 0 else 0):
            f = rng.normal(0, std, (h + self.margin_px, w + self.margin_px)).astype(np.int16)
            self._parts.append((np.clip(f, 0, 255).astype(np.uint8),
                                np.clip(-f.astype(np.int32), 0, 255).astype(np.uint8)))
            self._fields.append(f if int(np.abs(f.astype(np.int32)).max()) > 255 else None)
        self._stream = np.random.default_rng(self._seed + [1])

    def __bool__(self) -> bool:
        return bool(self._fields)

    def next(self) -> np.ndarray:
        return self._window(self._stream)

    def add_next(self, frame: np.ndarray) -> np.ndarray:
        """``frame`` (uint8) plus ``next()``, clipped to 0-255: a new frame, bit for bit
        ``cv2.add(frame.astype(np.int16), next(), dtype=cv2.CV_8U)``."""
        return self._add(frame, self._stream)

    def at(self, index: int) -> np.ndarray:
        return self._window(self._indexed(index))

    def add_at(self, frame: np.ndarray, index: int) -> np.ndarray:
        """``frame`` plus ``at(index)``, clipped to 0-255, as ``add_next``."""
        return self._add(frame, self._indexed(index))

    def _indexed(self, index: int) -> np.random.Generator:
        index = int(index)  # frames before a stream's start have negative indices
        return np.random.default_rng(self._seed + [2, int(index < 0), abs(index)])

    def _add(self, frame: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        # the field's positive and negative parts as uint8: adding one and subtracting the other,
        # each saturating, is the int16 sum clipped to 0-255 to the bit, at a third of its cost (no
        # int16 copy of the frame; a node adds a field to 60 frames a second)
        k, dy, dx = self._pick(rng)
        h, w = self.shape
        pos, neg = self._parts[k]
        return cv2.subtract(cv2.add(frame, pos[dy:dy + h, dx:dx + w]), neg[dy:dy + h, dx:dx + w])

    def _pick(self, rng: np.random.Generator) -> tuple[int, int, int]:
        """Which field, and the window's offset in it."""
        k = int(rng.integers(len(self._fields)))
        dy, dx = (int(v) for v in rng.integers(0, self.margin_px + 1, size=2))
        return k, dy, dx

    def _window(self, rng: np.random.Generator) -> np.ndarray:
        h, w = self.shape
        k, dy, dx = self._pick(rng)
        field = self._fields[k]
        if field is None:  # held as its uint8 parts: the same values, as int16
            pos, neg = self._parts[k]
            return pos[dy:dy + h, dx:dx + w].astype(np.int16) - neg[dy:dy + h, dx:dx + w]
        return field[dy:dy + h, dx:dx + w]  # a view: int16, the frame's shape


class TwinSensor:
    def __init__(self, params: Optional[SensorParams] = None, noise_frames: int = 8,
                 noise_std: float = 2.0):
        self.params = params or make_sensor_params("index")
        d = self.params.design
        self.contact_params = ContactParams(
            radius_mm=d.dome_radius_mm,
            normal_stiffness_n_per_mm15=d.normal_stiffness_n_per_mm15 * self.params.stiffness_scale,
            tangential_stiffness_n_per_mm=d.tangential_stiffness_n_per_mm * self.params.stiffness_scale,
            friction_coefficient=d.friction_coefficient * self.params.friction_scale,
        )
        planar = pin_rings(d.n_rings, d.pitch_mm) + self.params.pin_offsets_mm
        self.directions = lattice_to_dome(planar, d.dome_radius_mm)  # (217, 3) unit
        self.tip_radius_mm = d.dome_radius_mm - d.pin_length_mm
        rot = np.deg2rad(self.params.camera_rotation_deg)
        self._cam_rot = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
        self._centre_px = np.array([d.image_width / 2 + self.params.camera_offset_px[0],
                                    d.image_height / 2 + self.params.camera_offset_px[1]])
        self._focal = d.focal_px_per_rad * self.params.focal_scale
        self._marker_radius = (d.marker_radius_mm * self.params.marker_scale
                               * self.params.marker_size_jitter)
        self.background = self._background()
        # (what was drawn, the noise-free frame it gave, centres, radii, levels)
        self._clean: Optional[tuple] = None
        self.markers_drawn = 0  # frames whose markers were drawn, not reused from the last one
        self.markers_drawn_in_part = 0  # ... of them, those where only the markers that moved were
        self._noise = CameraNoise(self.background.shape, noise_std,
                                  [self.params.seed, zlib.crc32(self.params.name.encode())], noise_frames)
        self.reference_markers_px = self.project(self.marker_positions(None))[0]
        # the undeformed markers to the 1/16 px, and each one's neighbours there (within
        # _NEIGHBOUR_SPAN, the larger of dx and dy), for redrawing only the markers that moved
        self._reference_fixed = ref = np.round(self.reference_markers_px * _ONE).astype(np.int64)
        apart = np.abs(ref[:, None, :] - ref[None, :, :]).max(axis=2)
        self._neighbour_span = _NEIGHBOUR_SPAN * _ONE
        lists = [np.flatnonzero((row < self._neighbour_span) & (np.arange(len(ref)) != i))
                 for i, row in enumerate(apart)]
        width = max(len(v) for v in lists)
        self._neighbours = np.array([np.concatenate([v, np.full(width - len(v), i)])
                                     for i, v in enumerate(lists)])

    # -- geometry and camera -------------------------------------------------------------------
    def marker_positions(self, contact: Optional[Contact]) -> np.ndarray:
        """3-D marker positions (N, 3) in mm, displaced by the contact when given."""
        d = self.params.design
        tips = self.directions * self.tip_radius_mm
        if contact is None or not contact.in_contact:
            return tips
        return tips + marker_displacement(self.directions, contact, d.dome_radius_mm, d.radial_push,
                                          d.pin_length_mm + d.bump_height_mm, d.inward_follow,
                                          d.shear_gain)

    def project(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Equidistant lens at ``camera_distance_mm`` behind the dome's base: (N, 2) px, (N,) mm range."""
        d = self.params.design
        rel = points_mm + np.array([0.0, 0.0, d.camera_distance_mm])
        r_xy = np.hypot(rel[:, 0], rel[:, 1])
        angle = np.arctan2(r_xy, rel[:, 2])
        scale = self._focal * angle / np.maximum(r_xy, 1e-9)
        px = (rel[:, :2] * scale[:, None]) @ self._cam_rot.T
        px[:, 1] *= -1  # image rows grow downwards
        return self._centre_px + px, np.linalg.norm(rel, axis=1)

    def dome_radius_px(self) -> float:
        d = self.params.design
        rim = np.array([[d.dome_radius_mm, 0.0, 0.0]])
        return float(np.linalg.norm(self.project(rim)[0] - self._centre_px))

    def _background(self) -> np.ndarray:
        """The dark skin in the dome's circle, lit with a gradient and vignetting; black outside."""
        d, p = self.params.design, self.params
        h, w = d.image_height, d.image_width
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        cx, cy = self._centre_px
        rim = self.dome_radius_px() * 1.04
        rr = np.hypot(xx - cx, yy - cy) / rim
        skin = p.skin_level + p.light_gradient[0] * (xx - cx) / rim + p.light_gradient[1] * (yy - cy) / rim
        skin *= 1.0 - p.vignetting * np.clip(rr, 0, 1) ** 2
        img = np.where(rr <= 1.0, skin, 8.0)
        # the dome's edge: a slightly brighter rim where the skin meets the tip body
        img += 14.0 * np.exp(-((rr - 1.0) / 0.012) ** 2)
        return np.clip(img, 0, 255).astype(np.uint8)

    # -- rendering ------------------------------------------------------------------------------
    def render_markers(self, points_mm: np.ndarray, add_noise: bool = True) -> np.ndarray:
        """Draw the markers at ``points_mm`` over the background: a (720, 1280) uint8 frame."""
        p = self.params
        centres, distance = self.project(points_mm)
        radius_px = self._focal * self._marker_radius / distance
        # brightness falls off towards the rim, like the lighting of the skin
        rr = np.linalg.norm(centres - self._centre_px, axis=1) / max(self.dome_radius_px(), 1.0)
        levels = p.marker_level * (1.0 - 0.6 * p.vignetting * np.clip(rr, 0, 1) ** 2)
        c_fixed = np.round(centres * _ONE).astype(np.int64)
        r_fixed = np.round(radius_px * _ONE).astype(np.int64)
        level_int = levels.astype(np.int64)
        # what cv2 is asked to draw, to the 1/16 px: a contact that has not moved by that much since
        # the last frame (a grasp at rest, a fingertip out of contact) draws the same markers again
        key = np.concatenate([c_fixed.ravel(), r_fixed, level_int])
        if self._clean is not None and np.array_equal(key, self._clean[0]):
            img = self._clean[1]
        else:
            img = self._redrawn(c_fixed, r_fixed, level_int)
            if img is None:
                img = self.background.copy()
                self._draw(img, range(len(r_fixed)), c_fixed, r_fixed, level_int)
            img.setflags(write=False)  # kept for the next frame: nobody may draw on it
            self._clean = (key, img, c_fixed, r_fixed, level_int)
            self.markers_drawn += 1
        if add_noise and self._noise:
            return self._noise.add_next(img)  # a new frame
        return img.copy()

    @staticmethod
    def _draw(img: np.ndarray, which, c_fixed: np.ndarray, r_fixed: np.ndarray,
              level_int: np.ndarray) -> None:
        # plain ints for cv2 (numpy scalars cost more to convert than the circle takes to draw)
        xs, ys = c_fixed[:, 0].tolist(), c_fixed[:, 1].tolist()
        rs, levels = r_fixed.tolist(), level_int.tolist()
        for i in which:
            cv2.circle(img, (xs[i], ys[i]), rs[i], levels[i], -1, cv2.LINE_AA, _SHIFT)

    def _redrawn(self, c_fixed: np.ndarray, r_fixed: np.ndarray,
                 level_int: np.ndarray) -> Optional[np.ndarray]:
        """The last frame with only the markers that moved drawn again, or None where drawing them
        all is as cheap or where a moved marker's box meets another marker's.

        A filled circle changes only the pixels under it, blended with what was there: while no
        two markers' boxes (the circle, its anti-aliased edge and a pixel to spare) meet, each
        marker's pixels depend on the background and that marker alone, so putting the background
        back under the markers that moved and drawing them where they are now gives, to the bit,
        the frame that drawing every marker on the background gives."""
        if self._clean is None:
            return None
        _, last, c_old, r_old, l_old = self._clean
        moved = np.flatnonzero((c_fixed != c_old).any(axis=1) | (r_fixed != r_old) | (level_int != l_old))
        if moved.size > len(r_fixed) // 4:
            return None
        # boxes of whole pixels round each marker, now and before: radius, edge and a spare pixel
        half = np.maximum(r_fixed, r_old) + 2 * _ONE
        # markers that were `_NEIGHBOUR_SPAN` apart on the undeformed dome cannot meet while none has
        # drifted far from its place there; the moved ones are checked against the nearer ones
        drift = max(int(np.abs(c_fixed - self._reference_fixed).max()),
                    int(np.abs(c_old - self._reference_fixed).max()))
        if self._neighbour_span <= 2 * int(half.max()) + 2 * drift:
            return None
        near = self._neighbours[moved]  # (moved, k): their neighbours' indices (themselves as padding)
        reach = half[near] + half[moved][:, None]
        others = near != moved[:, None]
        for mine in (c_fixed[moved], c_old[moved]):
            for theirs in (c_fixed[near], c_old[near]):
                gap = np.abs(mine[:, None, :] - theirs)
                if ((gap[..., 0] < reach) & (gap[..., 1] < reach) & others).any():
                    return None
        img = last.copy()
        h, w = img.shape[:2]
        for i in moved.tolist():  # the background back under where each moved marker was
            x, y, r = int(c_old[i, 0]), int(c_old[i, 1]), int(half[i])
            x0, x1 = max((x - r) >> _SHIFT, 0), min(((x + r) >> _SHIFT) + 1, w)
            y0, y1 = max((y - r) >> _SHIFT, 0), min(((y + r) >> _SHIFT) + 1, h)
            if x0 < x1 and y0 < y1:
                img[y0:y1, x0:x1] = self.background[y0:y1, x0:x1]
        self._draw(img, moved.tolist(), c_fixed, r_fixed, level_int)
        self.markers_drawn_in_part += 1
        return img

    def observe(self, pose: ContactPose, add_noise: bool = True) -> tuple[np.ndarray, Contact]:
        """Solve the contact for ``pose`` and render the frame it produces."""
        contact = solve_contact(pose, self.contact_params)
        return self.render_markers(self.marker_positions(contact), add_noise), contact

    def render_contact(self, contact: Contact, add_noise: bool = True) -> np.ndarray:
        """Render an already solved contact (the simulated world solves its own contacts)."""
        return self.render_markers(self.marker_positions(contact), add_noise)

    def reference_frame(self, add_noise: bool = False) -> np.ndarray:
        """The no-contact frame."""
        return self.render_markers(self.marker_positions(None), add_noise)

    def marker_displacement_px(self, contact: Contact) -> np.ndarray:
        """(N, 2) image displacement of every marker from its no-contact position."""
        return self.project(self.marker_positions(contact))[0] - self.reference_markers_px
