"""The grasp frame (summed fingertip forces) and the rate of change of its shear.

**Sum, not average.** The paper's text defines the grasp frame with "the sum of the shear forces
across all fingers" (Section "Static robot with external disturbance") and takes Fx, Fy "as the sum
from each fingertip" and Fz as "the sum of the normal force experienced by all fingers"
(leader-follower); only the caption of the grasp-frame figure says "averaging". We follow the text.
The leader-follower's F_max agree with it: F_x,max = F_y,max = 20 N and F_z,max = 60 N are five
times the per-sensor label ranges (|Fx|, |Fy| <= 4 N, Fz <= 12 N). The gains act on sums, so an
average would need gains five times larger.

**Rate in N/s.** The paper's algorithm writes ``dFy = Fy[i] - Fy[i - 50]`` but reports dF and its
settling band (+-0.05 N/s, error under 0.25 N/s) in N/s, so ``ShearRate`` divides the 50-sample
difference by the time it spans: ``(F[i] - F[i-50]) / (t[i] - t[i-50])``. At the paper's 60 Hz
(50 samples = 0.83 s) this is 1.2 times the bare difference in newtons; it does not depend on the
loop rate, and a late tick does not masquerade as a jump in load.

**When it is ready.** As in the algorithm (``if i >= delta``), the first rate comes with the sample
of index 50, i.e. the 51st pushed: there must be a sample 50 samples back.

**Fewer than five fingers.** A fingertip whose reading is stale (its node died) is left out, and
``GraspFrame.from_fingers(..., total=5)`` scales the sum of the others by ``total / n``: four
fingers read four fifths of a symmetric grasp's load, and the gains act on sums of five. The set
of fingers changes the sum by a step that is no change of load, so ``GraspFrameTracker`` forms the
frame tick by tick and gives, on the tick the set changes, ``rebase_n``: the step the change of
fingers alone makes (measured on the fingers both sets share, at the last tick each set was read).
A controller that keeps a history of sums (``ShearRate``, a leader-follower's baseline) adds it to
that history, so no rate, derivative or velocity sees the step.

**Least squares (not the paper's, an option).** ``method="least_squares"`` fits a straight line to
all the ``window + 1`` samples instead of differencing the two ends. On white noise of sd s at a
steady rate it scatters by ``s / dt sqrt(12 / (n (n^2 - 1)))`` (``n = window + 1`` samples ``dt``
apart) against ``s / dt sqrt(2) / window`` for the difference: at 10 samples a little less than the
difference at 14 (0.095 and 0.101 s / dt), centred 5 samples back instead of 7. That is two samples
less delay in a loop whose gains the latency limits (docs/experiments.md).

Example:

>>> from control_pc.controllers.grasp_frame import GraspFrame, ShearRate
>>> frame = GraspFrame.from_fingers({"thumb": (0.1, -0.2, 1.0), "index": (0.3, 0.5, 2.0)})
>>> round(frame.fx_n, 6), round(frame.fy_n, 6), round(frame.fz_n, 6)
(0.4, 0.3, 3.0)
>>> rate = ShearRate(window=2)
>>> rate.push(0.0, 0.0, 0.0), rate.push(0.5, 1.0, 0.0), rate.push(1.0, 2.0, -1.0)
(None, None, (2.0, -1.0))
>>> GraspFrame.from_fingers({"thumb": (0.0, 1.0, 2.0), "index": (0.0, 3.0, 2.0)}, total=4).fy_n
8.0
>>> fit = ShearRate(window=2, method="least_squares")
>>> fit.push(0.0, 0.0, 0.0), fit.push(0.5, 1.0, 0.0), fit.push(1.0, 2.0, -1.0)
(None, None, (2.0, -1.0))
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Optional


@dataclass(frozen=True)
class GraspFrame:
    """Summed fingertip forces in newtons: shear ``fx_n``, ``fy_n`` and normal ``fz_n``.

    ``fingers``: the fingers summed; ``scale``: what their sum was multiplied by (``total / n``, 1
    with every finger); ``rebase_n``: on the tick the set of fingers changed (``GraspFrameTracker``),
    the step in (fx, fy, fz) that the change alone makes, else None."""

    fx_n: float
    fy_n: float
    fz_n: float
    fingers: tuple[str, ...] = ()
    scale: float = 1.0
    rebase_n: Optional[tuple[float, float, float]] = None

    @classmethod
    def from_fingers(cls, forces_n: Mapping[str, Sequence[float]], total: Optional[int] = None) -> GraspFrame:
        """Sum a mapping finger -> (fx_n, fy_n, fz_n) (each in that fingertip's sensor frame);
        with ``total``, scale the sum to that many fingers (``total / len(forces_n)``)."""
        if not forces_n:
            raise ValueError("a grasp frame needs the forces of at least one fingertip")
        n = len(forces_n)
        if total is not None and int(total) < n:
            raise ValueError(f"total {total} is fewer than the {n} fingers given")
        fx = fy = fz = 0.0
        for finger, force in forces_n.items():
            x, y, z = _checked(finger, force)
            fx += x
            fy += y
            fz += z
        scale = 1.0 if total is None else int(total) / n
        return cls(fx * scale, fy * scale, fz * scale, tuple(forces_n), scale)


def _checked(finger: str, force: Sequence[float]) -> tuple[float, float, float]:
    if len(force) != 3:
        raise ValueError(f"finger '{finger}': expected (fx_n, fy_n, fz_n), got {force!r}")
    x, y, z = (float(v) for v in force)
    if not all(math.isfinite(v) for v in (x, y, z)):
        raise ValueError(f"finger '{finger}': forces must be finite, got {force!r}")
    return x, y, z


def _scaled_sum(forces_n: Mapping[str, Sequence[float]], fingers, total: int) -> tuple[float, float, float]:
    fingers = list(fingers)
    scale = total / len(fingers)
    return tuple(scale * sum(float(forces_n[f][i]) for f in fingers) for i in range(3))


class GraspFrameTracker:
    """Forms each tick's grasp frame from the fingers given (the fresh ones), scaled to ``total``,
    and says by how much a change of fingers alone stepped it (``GraspFrame.rebase_n``).

    When fingers drop out, the step is measured on the previous tick's forces (the last tick the
    old set was read whole); when fingers come back, on this tick's. A change that does both adds
    the two; one that keeps no finger at all measures the step as the whole change since the
    previous tick (the rate of that one tick is lost, nothing jumps).

    >>> tracker = GraspFrameTracker(total=2)
    >>> tracker.form({"thumb": (0.0, 1.0, 2.0), "index": (0.0, 3.0, 2.0)}).fy_n
    4.0
    >>> frame = tracker.form({"thumb": (0.0, 1.1, 2.0)})  # index dropped out: 2 x 1.1
    >>> round(frame.fy_n, 6), frame.rebase_n  # the step the drop alone makes: 2 x 1.0 - 4.0
    (2.2, (0.0, -2.0, 0.0))
    """

    def __init__(self, total: int = 5):
        if int(total) < 1:
            raise ValueError(f"total must be >= 1 finger, got {total}")
        self.total = int(total)
        self._previous: Optional[dict] = None  # finger -> (fx, fy, fz) of the previous tick

    def reset(self) -> None:
        self._previous = None

    def form(self, forces_n: Mapping[str, Sequence[float]]) -> GraspFrame:
        current = {f: _checked(f, v) for f, v in forces_n.items()}
        frame = GraspFrame.from_fingers(current, self.total)
        previous, self._previous = self._previous, current
        if previous is None or set(previous) == set(current):
            return frame
        kept = [f for f in previous if f in current]
        if kept:
            n = self.total
            drop = [a - b for a, b in zip(_scaled_sum(previous, kept, n), _scaled_sum(previous, previous, n))]
            add = [a - b for a, b in zip(_scaled_sum(current, current, n), _scaled_sum(current, kept, n))]
            step = tuple(d + a for d, a in zip(drop, add))
        else:
            old = _scaled_sum(previous, previous, self.total)
            step = tuple(n - o for n, o in zip((frame.fx_n, frame.fy_n, frame.fz_n), old))
        return dataclasses.replace(frame, rebase_n=step)


RATE_METHODS = ("difference", "least_squares")


class ShearRate:
    """Rate of change of the summed shear over ``window`` samples, in N/s.

    ``method="difference"`` (the paper's): the backward difference ``(F[i] - F[i-window]) / (t[i] -
    t[i-window])``; ``"least_squares"``: the slope of the least-squares line through the
    ``window + 1`` samples ``i-window .. i`` (at their own times). ``push(time_s, fx_n, fy_n)``
    returns ``(delta_fx_n_per_s, delta_fy_n_per_s)`` once a sample ``window`` samples back exists,
    else ``None``; the last value is kept in ``rate``.

    ``window_s`` (not the paper's; it replaces ``window``): the window reaches back to the newest
    sample at least ``window_s`` seconds old, however many ticks that is. On a loop that ticks
    evenly at 1 / dt it is the ``window_s / dt``-sample window; on one that ticks unevenly it keeps
    the span, where a window of samples stretches and shrinks with the ticks.
    """

    def __init__(self, window: int = 50, method: str = "difference",
                 window_s: Optional[float] = None) -> None:
        if int(window) < 1:
            raise ValueError(f"window must be >= 1 sample, got {window}")
        if method not in RATE_METHODS:
            raise ValueError(f"rate method must be one of {RATE_METHODS}, got {method!r}")
        if window_s is not None and not (math.isfinite(window_s) and window_s > 0):
            raise ValueError(f"window_s must be a positive number of seconds, got {window_s!r}")
        self.window = int(window)
        self.method = method
        self.window_s = None if window_s is None else float(window_s)
        self._samples: deque[tuple[float, float, float]] = deque(
            maxlen=None if self.window_s is not None else self.window + 1)
        self.rate: Optional[tuple[float, float]] = None

    @property
    def ready(self) -> bool:
        return self.rate is not None

    def __len__(self) -> int:
        return len(self._samples)

    @property
    def span_s(self) -> Optional[float]:
        """The seconds the last rate was taken over (newest sample's time less the oldest's in
        the window); None before the window has filled."""
        if self.rate is None or len(self._samples) < 2:
            return None
        return self._samples[-1][0] - self._samples[0][0]

    def reset(self) -> None:
        self._samples.clear()
        self.rate = None

    def shift(self, dfx_n: float, dfy_n: float) -> None:
        """Add ``(dfx_n, dfy_n)`` to every sample held: the sums stepped by that much for a reason
        that is no change of load (a finger dropped out or came back, ``GraspFrame.rebase_n``), so
        the window's history is moved with them and the rate does not see the step."""
        dfx_n, dfy_n = float(dfx_n), float(dfy_n)
        if not (math.isfinite(dfx_n) and math.isfinite(dfy_n)):
            raise ValueError(f"shift must be finite, got ({dfx_n!r}, {dfy_n!r})")
        self._samples = deque(((t, fx + dfx_n, fy + dfy_n) for t, fx, fy in self._samples),
                              maxlen=self._samples.maxlen)

    def push(self, time_s: float, fx_n: float, fy_n: float) -> Optional[tuple[float, float]]:
        time_s, fx_n, fy_n = float(time_s), float(fx_n), float(fy_n)
        if not all(math.isfinite(v) for v in (time_s, fx_n, fy_n)):
            raise ValueError(f"time and shear must be finite, got t={time_s!r}, fx={fx_n!r}, fy={fy_n!r}")
        if self._samples and time_s <= self._samples[-1][0]:
            raise ValueError(
                f"time_s {time_s} is not after the previous sample's {self._samples[-1][0]};"
                " feed one monotonic clock")
        self._samples.append((time_s, fx_n, fy_n))
        if self.window_s is not None:
            # a microsecond's grace, so that n ticks of 1/rate reach back n ticks despite rounding
            span_s = self.window_s - 1e-6
            while len(self._samples) > 2 and time_s - self._samples[1][0] >= span_s:
                self._samples.popleft()  # the next one back is old enough on its own
            if time_s - self._samples[0][0] < span_s:
                return None
        elif len(self._samples) <= self.window:
            return None
        if self.method == "least_squares":
            self.rate = _least_squares_slopes(self._samples)
            return self.rate
        t0, fx0, fy0 = self._samples[0]
        span_s = time_s - t0
        self.rate = ((fx_n - fx0) / span_s, (fy_n - fy0) / span_s)
        return self.rate


def _least_squares_slopes(samples: Sequence[tuple[float, float, float]]) -> tuple[float, float]:
    """Slopes of the least-squares lines of fx and fy against t (times relative to the first, so
    the sums stay well conditioned on a long-running clock)."""
    t0 = samples[0][0]
    n = len(samples)
    t_mean = sum(s[0] - t0 for s in samples) / n
    fx_mean = sum(s[1] for s in samples) / n
    fy_mean = sum(s[2] for s in samples) / n
    stt = sxt = syt = 0.0
    for t, fx, fy in samples:
        dt = t - t0 - t_mean
        stt += dt * dt
        sxt += dt * (fx - fx_mean)
        syt += dt * (fy - fy_mean)
    return sxt / stt, syt / stt
