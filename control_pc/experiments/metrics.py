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


def backward_rate(t: Sequence[float], x: Sequence[float], window: int,
                  method: str = "difference", window_s: Optional[float] = None) -> np.ndarray:
    """The controller's shear rate of ``x`` at every sample, offline: ``ShearRate`` itself (the
    same window, in samples or with ``window_s`` in seconds, and the same method) run over the
    samples, so the truth is differenced exactly as the loop differenced the reading. nan until the
    window is full, and from a nan sample until it has filled again."""
    if method not in RATE_METHODS:  # ShearRate says the same; checked before any sample
        raise ValueError(f"rate method must be one of {RATE_METHODS}, got {method!r}")
    rate = ShearRate(int(window), method, window_s)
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
