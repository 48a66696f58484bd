"""The pure mechanics of the simulated world: how a fingertip's normal force follows the hand's
motor, how the object balances between thumb and fingers, and the tangential (Mindlin) law.

The world steps at 1 kHz, five contacts at a time: arrays that small cost numpy more in calls than
in arithmetic, so the step runs on plain floats (``NormalLaw.force_at``, ``balance_normal_floats``,
``mindlin_floats``, ``np_sum``), with the arithmetic of the array functions beside them done in the
same order, so both give the same values to the bit (``tests/test_world_stepping.py``).

The normal path from motor to object is a chain of springs in series: the elastic finger joint
(linear), the fingertip dome (Hertz, the twin's ``k_n z^1.5``) and the object's wall (linear, plus a
relaxing Maxwell branch and any permanent dent). The tangential law is the twin's
(``microtac_farm.sim.twin.contact``): the same stiffness, slip distance and partial-slip force, so the
forces the world integrates are the ones the fingertips' frames are rendered from.

Example::

    law = NormalLaw(joint_n_per_mm=1.0, hertz_n_per_mm15=1.5, wall_n_per_mm=1.2)
    law.force_n(np.array([0.5, 1.0]))          # N, for 0.5 and 1.0 mm of motor travel past contact
    hertz_depth_mm(law.force_n(1.0), 1.5)       # how far the dome is pressed in
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np


def row_norm(v: np.ndarray) -> np.ndarray:
    """The Euclidean norm of each row: ``np.linalg.norm(v, axis=1)``, the same sums in the same
    order, without its overhead (the world takes several every step)."""
    return np.sqrt(np.add.reduce(v * v, axis=1))


def np_sum(values) -> float:
    """The sum of floats as ``np.sum`` of a 1-D float64 array of them gives it, to the bit: in order
    up to 7 values; from 8, eight running sums (every eighth value each), paired at the end, then
    the values left over in order (numpy's pairwise summation, one block)."""
    n = len(values)
    if n < 8:
        total = 0.0
        for v in values:
            total += v
        return total
    acc = list(values[:8])
    i, end = 8, n - n % 8
    while i < end:
        for k in range(8):
            acc[k] += values[i + k]
        i += 8
    total = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]))
    for v in values[i:]:
        total += v
    return total


def hertz_depth_mm(fz_n, k_n: float):
    """The dome's indentation for a normal force: z = (F / k_n)^(2/3)."""
    return (np.maximum(fz_n, 0.0) / k_n) ** (2.0 / 3.0)


@dataclass
class NormalLaw:
    """Force of one contact against the travel that compresses its chain (joint + dome + wall)."""

    joint_n_per_mm: float
    hertz_n_per_mm15: float
    wall_n_per_mm: float
    max_force_n: float = 40.0

    def __post_init__(self) -> None:
        f = np.concatenate([[0.0], np.geomspace(1e-5, self.max_force_n, 4000)])
        self._f = f
        self._x = f / self.joint_n_per_mm + hertz_depth_mm(f, self.hertz_n_per_mm15) + f / self.wall_n_per_mm
        self._fl, self._xl = self._f.tolist(), self._x.tolist()

    def travel_mm(self, fz_n):
        return np.interp(fz_n, self._f, self._x)

    def force_n(self, travel_mm):
        """Force for a compressed length (0 for a gap); beyond the table it grows at the joint rate."""
        t = np.asarray(travel_mm, dtype=float)
        f = np.interp(t, self._x, self._f, left=0.0, right=np.nan)
        over = np.isnan(f)
        if over.any():
            f = np.where(over, self.max_force_n + (t - self._x[-1]) * self.joint_n_per_mm, f)
        return f

    def force_at(self, travel_mm: float) -> float:
        """``force_n`` of one travel as a float, with ``np.interp``'s arithmetic (the same value)."""
        xs, fs = self._xl, self._fl
        if travel_mm != travel_mm:  # NaN
            return travel_mm
        if travel_mm < xs[0]:
            return 0.0
        last = len(xs) - 1
        if travel_mm > xs[last]:
            return self.max_force_n + (travel_mm - xs[last]) * self.joint_n_per_mm
        j = bisect_right(xs, travel_mm) - 1
        if j == last or xs[j] == travel_mm:
            return fs[j]
        slope = (fs[j + 1] - fs[j]) / (xs[j + 1] - xs[j])
        return slope * (travel_mm - xs[j]) + fs[j]

    def stiffness_at(self, travel_mm: float) -> float:
        """``stiffness_n_per_mm`` of one travel as a float."""
        h = 1e-3
        return (self.force_at(travel_mm + h) - self.force_at(travel_mm - h)) / (2 * h) + 1e-6

    def stiffness_n_per_mm(self, travel_mm):
        """dF/dx, for Newton steps (the slope of the table)."""
        t = np.asarray(travel_mm, dtype=float)
        h = 1e-3
        # one table look-up for both sides of the difference (the world calls this every step)
        both = self.force_n(np.concatenate([np.ravel(t + h), np.ravel(t - h)]))
        n = both.size // 2
        return ((both[:n] - both[n:]) / (2 * h) + 1e-6).reshape(t.shape)


def _settle_shift(residual, slope, shift_guess_mm: float, max_shift_mm: float):
    """The shift ``s`` where ``residual(s)[0]`` (the fingers' push less the thumb's and the load,
    rising in ``s``) is zero: Newton from the guess (the object moves little between steps),
    bisection where Newton loses its way, the stop where neither side can hold the load. Returns
    ``(s, *residual(s)[1:])``."""
    s = float(shift_guess_mm)
    r, ff, ft = residual(s)
    if abs(r) < 1e-6:
        return s, ff, ft
    for _ in range(8):
        s_new = min(max(s - r / slope(s), -max_shift_mm), max_shift_mm)
        r_new, ff, ft = residual(s_new)
        if abs(r_new) >= abs(r) and abs(r) > 1e-4:
            break  # Newton lost its way (a contact opened or closed): bisect instead
        s, r = s_new, r_new
        if abs(r) < 1e-5:
            return s, ff, ft
    lo, hi = -max_shift_mm, max_shift_mm
    r_lo, r_hi = residual(lo)[0], residual(hi)[0]
    if r_lo > 0 or r_hi < 0:  # the load exceeds what either side can hold: push to the stop
        s = lo if r_lo > 0 else hi
        _, ff, ft = residual(s)
        return s, ff, ft
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if residual(mid)[0] > 0:
            hi = mid
        else:
            lo = mid
    s = 0.5 * (lo + hi)
    _, ff, ft = residual(s)
    return s, ff, ft


def balance_normal(law: NormalLaw, finger_travel_mm: np.ndarray, thumb_travel_mm: float,
                   load_toward_fingers_n: float, shift_guess_mm: float = 0.0,
                   max_shift_mm: float = 40.0) -> tuple[float, np.ndarray, float]:
    """Where the object settles between thumb and fingers.

    The object shifts by ``s`` towards the fingers until the fingers push back with what the thumb
    pushes plus the external load: ``sum F_i(x_i + s) - F_t(x_t - s) = load``. Returns
    ``(s, finger forces, thumb force)``. With no contact on either side and no load the object stays.
    """

    # the fingers' and the thumb's travels in one array, so each look-up of the law is one call:
    # the thumb is the last element
    finger_travel_mm = np.asarray(finger_travel_mm, dtype=float)
    sign = np.append(np.ones(finger_travel_mm.size), -1.0)
    travel = np.append(finger_travel_mm, float(thumb_travel_mm))

    def residual(s: float) -> tuple[float, np.ndarray, float]:
        f = law.force_n(travel + sign * s)
        ff, ft = f[:-1], float(f[-1])
        return float(ff.sum() - ft - load_toward_fingers_n), ff, ft

    def slope(s: float) -> float:
        k = law.stiffness_n_per_mm(travel + sign * s)
        return float(k[:-1].sum() + k[-1])

    return _settle_shift(residual, slope, shift_guess_mm, max_shift_mm)


def balance_normal_floats(law: NormalLaw, finger_travel_mm: list, thumb_travel_mm: float,
                          load_toward_fingers_n: float, shift_guess_mm: float = 0.0,
                          max_shift_mm: float = 40.0) -> tuple[float, list, float]:
    """``balance_normal`` on plain floats (what the world steps on): the same iterations and the
    same values; returns ``(s, finger forces as a list, thumb force)``."""

    def residual(s: float) -> tuple[float, list, float]:
        ff = [law.force_at(t + s) for t in finger_travel_mm]
        ft = law.force_at(thumb_travel_mm - s)
        return np_sum(ff) - ft - load_toward_fingers_n, ff, ft

    def slope(s: float) -> float:
        fingers = np_sum([law.stiffness_at(t + s) for t in finger_travel_mm])
        return fingers + law.stiffness_at(thumb_travel_mm - s)

    return _settle_shift(residual, slope, shift_guess_mm, max_shift_mm)


def slip_distance_floats(fz_n: list, depth_mm: list, friction: float, k_t2: float) -> list:
    """``slip_distance_mm`` of each contact, on plain floats."""
    out = []
    for f, d in zip(fz_n, depth_mm):
        kt = k_t2 * math.sqrt(max(d, 0.0) / 2.0)
        out.append(1.5 * friction * max(f, 0.0) / max(kt, 1e-12) if kt > 0 else 0.0)
    return out


def mindlin_floats(shear_mm: list, fz_n: list, s_star_mm: list, friction: float) -> list:
    """``mindlin_force_n`` on plain floats: each contact's (x, y) shear in, its (x, y) force out,
    given its slip distance (``slip_distance_floats``)."""
    out = []
    for (x, y), f, s_star in zip(shear_mm, fz_n, s_star_mm):
        s = math.sqrt(x * x + y * y)
        mu_n = friction * max(f, 0.0)
        u = min(max(s / max(s_star, 1e-12), 0.0), 1.0)
        t = mu_n * (1.0 - (1.0 - u) ** 1.5) if s_star > 0 else 0.0
        d = max(s, 1e-12)
        out.append((t * (x / d), t * (y / d)))
    return out


def tangential_stiffness_n_per_mm(depth_mm, k_t2: float):
    """The twin's k_t = k_t2 sqrt(z / 2 mm)."""
    return k_t2 * np.sqrt(np.maximum(depth_mm, 0.0) / 2.0)


def slip_distance_mm(fz_n, depth_mm, friction: float, k_t2: float):
    """s* = 1.5 mu Fz / k_t: beyond it the contact slides."""
    kt = tangential_stiffness_n_per_mm(depth_mm, k_t2)
    return np.where(kt > 0, 1.5 * friction * np.maximum(fz_n, 0.0) / np.maximum(kt, 1e-12), 0.0)


def mindlin_force_n(shear_mm: np.ndarray, fz_n, depth_mm, friction: float, k_t2: float) -> np.ndarray:
    """Tangential force (N, along the shear) of each contact for its elastic shear (N, 2) in mm:
    T = mu Fz (1 - (1 - s / s*)^1.5) up to s*, mu Fz beyond (the twin's ``solve_contact``)."""
    s = row_norm(shear_mm)
    s_star = slip_distance_mm(fz_n, depth_mm, friction, k_t2)
    mu_n = friction * np.maximum(fz_n, 0.0)
    u = np.clip(s / np.maximum(s_star, 1e-12), 0.0, 1.0)
    t = np.where(s_star > 0, mu_n * (1.0 - (1.0 - u) ** 1.5), 0.0)
    direction = shear_mm / np.maximum(s, 1e-12)[:, None]
    return t[:, None] * direction
