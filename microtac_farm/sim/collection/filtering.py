"""The paper's FT filtering: a 50-sample moving average, then a Butterworth low-pass over the tap.

"Data captured from the FT sensor at each time step was taken as a moving average across 50
samples, then a Butterworth filter was used to further smooth the signal across the entire
tap-and-shear movement." The moving average is the trailing one an FT driver computes at each time
step (the first samples average what has arrived so far); the Butterworth filter runs forwards and
backwards (``scipy.signal.sosfiltfilt``) over the whole tap, so it adds no lag of its own.
Pure functions of arrays.

Example::

    x = np.array([0.0, 3.0, 6.0, 9.0])
    moving_average(x, 2)                                   # [0.0, 1.5, 4.5, 7.5]
    y = filter_tap(np.ones((1000, 3)), 1000.0, FilterParams())
    bool(np.allclose(y, 1.0))                              # True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, sosfiltfilt

from microtac_farm.common.errors import ConfigError


@dataclass(frozen=True)
class FilterParams:
    """The two filter stages' parameters (recorded in ``collect_params.json``)."""

    moving_average_n: int = 50
    butter_order: int = 2
    butter_cutoff_hz: float = 10.0

    def __post_init__(self) -> None:
        if self.moving_average_n < 1:
            raise ConfigError(f"filter moving_average_n {self.moving_average_n} must be >= 1")
        if self.butter_order < 1:
            raise ConfigError(f"filter butter_order {self.butter_order} must be >= 1")
        if self.butter_cutoff_hz <= 0:
            raise ConfigError(f"filter butter_cutoff_hz {self.butter_cutoff_hz} must be positive")


DEFAULT_FILTERS = FilterParams()


def moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Trailing mean of the last ``n`` samples along axis 0 (of the first ``i + 1`` while ``i < n``).

    >>> moving_average(np.array([2.0, 4.0, 6.0, 8.0]), 3).tolist()
    [2.0, 3.0, 4.0, 6.0]
    """
    x = np.asarray(x, dtype=float)
    if n < 1:
        raise ValueError(f"moving average length {n} must be >= 1")
    c = np.cumsum(x, axis=0)
    out = np.empty_like(c)
    k = min(n, x.shape[0])
    counts = np.arange(1, k + 1).reshape((-1,) + (1,) * (x.ndim - 1))
    out[:k] = c[:k] / counts
    if x.shape[0] > n:
        out[n:] = (c[n:] - c[:-n]) / n
    return out


def butter_lowpass(x: np.ndarray, fs_hz: float, cutoff_hz: float, order: int) -> np.ndarray:
    """Zero-phase Butterworth low-pass along axis 0 (``butter`` + ``sosfiltfilt``).

    >>> y = butter_lowpass(np.ones(200), 1000.0, 10.0, 2)
    >>> bool(np.allclose(y, 1.0))
    True
    """
    if not 0 < cutoff_hz < fs_hz / 2:
        raise ConfigError(f"Butterworth cutoff {cutoff_hz} Hz must lie in (0, {fs_hz / 2}) Hz "
                          f"(half the FT rate {fs_hz} Hz)")
    sos = butter(order, cutoff_hz, btype="low", fs=fs_hz, output="sos")
    x = np.asarray(x, dtype=float)
    padlen = min(3 * (2 * sos.shape[0] + 1), x.shape[0] - 1)
    return sosfiltfilt(sos, x, axis=0, padlen=max(padlen, 0))


def filter_tap(forces: np.ndarray, fs_hz: float, params: FilterParams) -> np.ndarray:
    """Both stages over one tap-and-shear movement: (N, k) raw samples -> (N, k) filtered."""
    smoothed = moving_average(forces, params.moving_average_n)
    return butter_lowpass(smoothed, fs_hz, params.butter_cutoff_hz, params.butter_order)


def interpolate_at(t: float, times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of each column of ``values`` (N, k) sampled at ``times`` (N,) at ``t``.

    >>> interpolate_at(0.5, np.array([0.0, 1.0]), np.array([[0.0, 2.0], [1.0, 4.0]])).tolist()
    [0.5, 3.0]
    """
    times = np.asarray(times, dtype=float)
    values = np.asarray(values, dtype=float).reshape(times.shape[0], -1)
    if not times[0] <= t <= times[-1]:
        raise ValueError(f"time {t:.6f} s lies outside the samples' span [{times[0]:.6f}, {times[-1]:.6f}] s")
    return np.array([np.interp(t, times, values[:, j]) for j in range(values.shape[1])])
