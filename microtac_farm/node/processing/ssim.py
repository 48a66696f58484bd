"""Structural similarity (Wang et al. 2004) against a fixed no-contact reference frame.

Matches ``skimage.metrics.structural_similarity`` with its defaults (7x7 uniform window, sample
covariance, K1=0.01, K2=0.03, border of 3 px ignored), computed with OpenCV box filters in float32.
The reference's local mean and variance are computed once, so each frame costs three box filters.

Example::

    ref = SSIMReference(reference_gray)
    score = ref.score(frame_gray)   # 1.0 means undeformed
"""

from __future__ import annotations

import cv2
import numpy as np

K1, K2 = 0.01, 0.03


def _box(image: np.ndarray, win_size: int) -> np.ndarray:
    return cv2.boxFilter(image, cv2.CV_32F, (win_size, win_size), normalize=True,
                         borderType=cv2.BORDER_REFLECT)


class SSIMReference:
    """Precomputed statistics of a reference image; ``score(image)`` gives the mean SSIM."""

    def __init__(self, reference: np.ndarray, win_size: int = 7, data_range: float = 255.0):
        if reference.ndim != 2:
            raise ValueError(f"SSIM reference must be a 2-D grey image, got shape {reference.shape}")
        if win_size % 2 == 0 or win_size < 3:
            raise ValueError("win_size must be odd and >= 3")
        if min(reference.shape) < win_size:
            raise ValueError(f"image {reference.shape} is smaller than the {win_size}px window")
        self.shape = reference.shape
        self.win_size = win_size
        n = win_size * win_size
        self._cov_norm = n / (n - 1.0)
        self._c1 = (K1 * data_range) ** 2
        self._c2 = (K2 * data_range) ** 2
        self._pad = (win_size - 1) // 2
        x = reference.astype(np.float32)
        self._x = x
        self._ux = _box(x, win_size)
        self._vx = self._cov_norm * (_box(x * x, win_size) - self._ux * self._ux)

    def score(self, image: np.ndarray) -> float:
        if image.shape != self.shape:
            raise ValueError(f"image shape {image.shape} differs from the reference's {self.shape}")
        w = self.win_size
        y = image.astype(np.float32)
        uy = _box(y, w)
        vy = self._cov_norm * (_box(y * y, w) - uy * uy)
        vxy = self._cov_norm * (_box(self._x * y, w) - self._ux * uy)
        ux = self._ux
        s = ((2 * ux * uy + self._c1) * (2 * vxy + self._c2)) / (
            (ux * ux + uy * uy + self._c1) * (self._vx + vy + self._c2)
        )
        p = self._pad
        return float(s[p:-p, p:-p].mean(dtype=np.float64))


def ssim(a: np.ndarray, b: np.ndarray, win_size: int = 7, data_range: float = 255.0) -> float:
    """Mean SSIM of two grey images of equal shape."""
    return SSIMReference(a, win_size, data_range).score(b)
