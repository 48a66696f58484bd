"""The experiments' metrics, as the paper defines them (pure functions of arrays).

Example::

    settling_time_s(t, delta_fy, end_of_input_s=3.5, band=0.05)
    steady_state_error(t, delta_fy, settled_at_s, window_s=2.0)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Optional

import numpy as np

from control_pc.controllers.grasp_frame import RATE_METHODS, ShearRate

#: the paper's numbers, for the summaries
PAPER = {
    "exp1": {"settling_band_n_per_s": 0.05, "settling_limit_s": 0.5, "settling_mean_s": 0.32,
             "steady_state_error_n_per_s": 0.0023, "ramp_limit_n_per_s": 0.25, "crush_force_full_n": 9.0},
    "exp2": {"trials": 20, "failures": 0},
    "exp3": {"input_threshold_n": 0.2},
}


def exp1_passed(kind: str, grasped: bool, settling_s: float, max_error_to_end_n_per_s: float,
                dropped: Optional[bool], crushed: Optional[bool]) -> Optional[bool]:
    """The paper's criteria for one trial of experiment 1, no looser: never dropped, never crushed,
    and a step settles into +-0.05 N/s within 0.5 s, a ramp's error stays under 0.25 N/s from the
    input's start to the trial's end (not only while the rice goes in). nan fails; an outcome not
    known (None) leaves the trial not judged (``verdict``)."""
    p = PAPER["exp1"]
    if kind == "step":
        met = bool(settling_s <= p["settling_limit_s"])
    elif kind == "ramp":
        met = bool(max_error_to_end_n_per_s <= p["ramp_limit_n_per_s"])
    else:
        raise ValueError(f"exp1 input must be 'step' or 'ramp', got {kind!r}")
    return verdict(bool(grasped), met, not_any(dropped, crushed))


def within_paper_steady_state(error_n_per_s: Optional[float]) -> Optional[bool]:
    """Whether a trial's steady-state error is at or under the paper's 0.0023 N/s (None when it has
    none: a ramp, or a step that never settled). Reported beside the criteria, not one of them: the
    paper gives it as its mean result."""
    if error_n_per_s is None or not np.isfinite(error_n_per_s):
        return None
    return bool(error_n_per_s <= PAPER["exp1"]["steady_state_error_n_per_s"])


def crush_force_at(crush_force_n: Sequence[float], crushed: Sequence[float]) -> Optional[float]:
    """The crush force the world is calibrated to, for one trial: at the tick the cup was crushed,
    else the lowest over the trial (it falls as the cup empties). None without the truth."""
    c, k = np.asarray(crush_force_n, float), np.asarray(crushed, float)
    if not np.any(np.isfinite(c)):
        return None
    hit = np.flatnonzero(np.isfinite(c) & (k > 0.5))
    return float(c[hit[0]]) if hit.size else float(np.nanmin(c))


def settling_time_s(t: Sequence[float], error: Sequence[float], end_of_input_s: float,
                    band: float = 0.05) -> float:
    """Time from the end of the input until the error enters ``+-band`` for good (0 when it never
    leaves the band after the input; inf when it is still outside at the end of the record)."""
    t, e = np.asarray(t, float), np.asarray(error, float)
    after = t >= end_of_input_s
    if not np.any(after):
        return float("inf")
    outside = np.flatnonzero(after & (np.abs(e) > band))
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == len(t) - 1:
        return float("inf")
    return float(t[last + 1] - end_of_input_s)


def steady_state_error(t: Sequence[float], error: Sequence[float], from_s: float,
                       window_s: float = 2.0) -> float:
    """Mean |error| over ``window_s`` after ``from_s`` (the paper: averaged over 2 s after settling);
    ticks without a value (a held tick, the window refilling) are left out, not averaged in as NaN."""
    t, e = np.asarray(t, float), np.asarray(error, float)
    sel = (t >= from_s) & (t <= from_s + window_s) & np.isfinite(e)
    return float(np.mean(np.abs(e[sel]))) if np.any(sel) else float("nan")


def max_abs_between(t: Sequence[float], x: Sequence[float], start_s: float, end_s: float) -> float:
    t, x = np.asarray(t, float), np.asarray(x, float)
    sel = (t >= start_s) & (t <= end_s) & np.isfinite(x)
    return float(np.max(np.abs(x[sel]))) if np.any(sel) else float("nan")


def mean_abs_error(predicted: Sequence[float], truth: Sequence[float]) -> float:
    p, q = np.asarray(predicted, float), np.asarray(truth, float)
    ok = np.isfinite(p) & np.isfinite(q)
    return float(np.mean(np.abs(p[ok] - q[ok]))) if np.any(ok) else float("nan")


def drift_m(positions_m: np.ndarray) -> float:
    """How far a position wandered over a stretch (max distance from where it started), in metres."""
    p = np.asarray(positions_m, float)
    if len(p) < 2:
        return 0.0
    return float(np.max(np.linalg.norm(p - p[0], axis=1)))


def stop_time_s(t: Sequence[float], speed_m_s: Sequence[float], from_s: float, threshold_m_s: float = 1e-3
                ) -> Optional[float]:
    """Time from ``from_s`` (the leader lets go) until the speed stays under ``threshold_m_s``."""
    t, v = np.asarray(t, float), np.asarray(speed_m_s, float)
    after = t >= from_s
    moving = np.flatnonzero(after & (v > threshold_m_s))
    if moving.size == 0:
        return 0.0
    last = moving[-1]
    if last == len(t) - 1:
        return None
    return float(t[last + 1] - from_s)


def slope_per_s(t: Sequence[float], x: Sequence[float]) -> float:
    """Least-squares slope of ``x`` against ``t`` (units of x per second); nan under 3 finite samples."""
    t, x = np.asarray(t, float), np.asarray(x, float)
    ok = np.isfinite(t) & np.isfinite(x)
    if np.count_nonzero(ok) < 3 or np.ptp(t[ok]) <= 0:
        return float("nan")
    return float(np.polyfit(t[ok], x[ok], 1)[0])


def backward_rate(t: Sequence[float], x: Sequence[float], window: Optional[int] = None,
                  method: str = "difference", window_s: Optional[float] = None) -> np.ndarray:
    """The controller's shear rate of ``x`` at every sample, offline: ``ShearRate`` itself (the
    same window, ``window`` samples or ``window_s`` seconds, exactly one, and the same method) run
    over the samples, so the truth is differenced exactly as the loop differenced the reading. nan
    until the window is full, and from a nan sample until it has filled again."""
    if method not in RATE_METHODS:  # ShearRate says the same; checked before any sample
        raise ValueError(f"rate method must be one of {RATE_METHODS}, got {method!r}")
    if (window is None) == (window_s is None):
        raise ValueError(f"give one of window (samples) and window_s (seconds),"
                         f" got {window!r} and {window_s!r}")
    rate = ShearRate(1 if window is None else int(window), method, window_s)
    t, x = np.asarray(t, float), np.asarray(x, float)
    out = np.full(x.shape, np.nan)
    for i, (ti, xi) in enumerate(zip(t.tolist(), x.tolist())):
        if not (np.isfinite(ti) and np.isfinite(xi)):
            rate.reset()
            continue
        got = rate.push(ti, 0.0, xi)
        if got is not None:
            out[i] = got[1]
    return out


def read_over_true(t: Sequence[float], truth: Sequence[float], read: Sequence[float], start_s: float,
                   end_s: float, span_s: float = 0.5) -> float:
    """How much of the truth's change from ``start_s`` to ``end_s`` the reading shows: the change of
    the reading's mean over the ``span_s`` before each, over the truth's. 1 when it reads the whole
    change, 0.6 when it reads 0.6 of it; a reading's latency does not enter, being at rest at both
    ends (nan where a span has no finite samples or the truth does not change)."""
    t, q, p = np.asarray(t, float), np.asarray(truth, float), np.asarray(read, float)

    def mean_before(x, at):
        sel = (t > at - span_s) & (t <= at) & np.isfinite(x)
        return float(np.mean(x[sel])) if np.any(sel) else float("nan")

    dq = mean_before(q, end_s) - mean_before(q, start_s)
    dp = mean_before(p, end_s) - mean_before(p, start_s)
    if not np.isfinite(dq) or not np.isfinite(dp) or abs(dq) < 1e-9:
        return float("nan")
    return float(dp / dq)


def summarise(values: Sequence[float]) -> dict:
    a = np.asarray([v for v in values if v is not None and np.isfinite(v)], float)
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "mean": float(a.mean()), "min": float(a.min()), "max": float(a.max())}


def verdict(*criteria: Optional[bool]) -> Optional[bool]:
    """A trial's outcome from its criteria, each True (met), False (failed) or None (not known):
    False when any failed, None (not judged) when none failed but one is not known, else True. An
    unknown criterion never passes a trial.

    >>> verdict(True, True), verdict(True, False, None), verdict(True, None)
    (True, False, None)
    """
    if any(c is False for c in criteria):
        return False
    if any(c is None for c in criteria):
        return None
    return True


def not_any(*flags: Optional[bool]) -> Optional[bool]:
    """True when every flag is known to be False (nothing happened), False when one is True, None
    when none is True but one is not known (``not_any(dropped, crushed)``)."""
    if any(f is True for f in flags):
        return False
    if any(f is None for f in flags):
        return None
    return True


class ReleaseDetector:
    """When the leader lets go of the bar, from the sensed grasp-frame forces (relative to the
    follower's baseline): after the leader has taken hold (some axis at or above ``threshold_n``
    for ``engage_s`` on end), every axis under ``threshold_n`` for ``quiet_s`` on end. The release
    is the start of that quiet stretch. ``quiet_s`` must outlast the leader's rests at the
    waypoints, where the forces fall under the threshold too. A sample with a non-finite force
    (no reading) breaks a stretch of either kind.

    >>> d = ReleaseDetector(0.2, quiet_s=1.0, engage_s=0.2)
    >>> [d.update(t / 10, [0.05, 0, 0]) for t in range(3)]  # quiet, but nobody has taken hold
    [None, None, None]
    >>> [d.update(t / 10, [1.0, 0, 0]) for t in range(3, 7)][-1], d.engaged
    (None, True)
    >>> [d.update(t / 10, [0.1, -0.1, 0.05]) for t in range(7, 18)][-1]  # quiet from 0.7 s
    0.7
    """

    def __init__(self, threshold_n: float, quiet_s: float, engage_s: float = 0.2):
        for name, v in (("threshold_n", threshold_n), ("quiet_s", quiet_s), ("engage_s", engage_s)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"release detector: {name} must be > 0, got {v!r}")
        self.threshold_n, self.quiet_s, self.engage_s = float(threshold_n), float(quiet_s), float(engage_s)
        self.engaged = False
        self.released_s: Optional[float] = None
        self._above_since: Optional[float] = None
        self._quiet_since: Optional[float] = None

    def update(self, t_s: float, force_rel_n: Sequence[float]) -> Optional[float]:
        """Take one sample; the release time once it is detected (and from then on), else None."""
        if self.released_s is not None:
            return self.released_s
        f = np.abs(np.asarray(force_rel_n, float))
        if not np.all(np.isfinite(f)):
            self._above_since = self._quiet_since = None
            return None
        if np.all(f < self.threshold_n):
            self._above_since = None
            if self.engaged:
                if self._quiet_since is None:
                    self._quiet_since = float(t_s)
                if t_s - self._quiet_since >= self.quiet_s:
                    self.released_s = self._quiet_since
            return self.released_s
        self._quiet_since = None
        if self._above_since is None:
            self._above_since = float(t_s)
        if t_s - self._above_since >= self.engage_s:
            self.engaged = True
        return None


def quiet_stretches(t: Sequence[float], force_rel_n: np.ndarray, threshold_n: float,
                    min_s: float) -> list[tuple[float, float]]:
    """``(start_s, end_s)`` of every stretch of at least ``min_s`` where every axis of the sensed
    force (rows of ``force_rel_n``) is under ``threshold_n``: where the follower commands no motion
    and the arm should stand still."""
    t = np.asarray(t, float)
    f = np.abs(np.asarray(force_rel_n, float)).reshape(len(t), -1)
    quiet = np.all(np.isfinite(f), axis=1) & np.all(f < threshold_n, axis=1)
    out, start = [], None
    for i, q in enumerate(quiet.tolist()):
        if q and start is None:
            start = i
        if start is not None and (not q or i == len(t) - 1):
            end = i if q else i - 1
            if t[end] - t[start] >= min_s:
                out.append((float(t[start]), float(t[end])))
            start = None
    return out


def speed_from_positions(t: Sequence[float], positions_m: np.ndarray) -> np.ndarray:
    """Speed (m/s) at each sample from the logged positions (backward difference; nan at the first
    sample and across a gap): the arm's speed where the rig reports no velocity."""
    t, p = np.asarray(t, float), np.asarray(positions_m, float)
    out = np.full(len(t), np.nan)
    if len(t) > 1:
        dt = np.diff(t)
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
        out[1:] = np.where(dt > 0, v, np.nan)
    return out
