"""The torch side of a dataset: images as float tensors in [0, 1]; random-shift and camera-noise
augmentation."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset


def random_shift(image: np.ndarray, max_px: int, rng: np.random.Generator) -> np.ndarray:
    """Shift by up to ``max_px`` in x and y, filling the uncovered border with the edge values
    (a camera that sat a little differently; the edges of these frames are dark skin). An image of
    several channels (``C x H x W``) shifts as one."""
    if max_px <= 0:
        return image
    dx, dy = rng.integers(-max_px, max_px + 1, size=2)
    padded = np.pad(image, [(0, 0)] * (image.ndim - 2) + [(max_px, max_px)] * 2, mode="edge")
    h, w = image.shape[-2:]
    return padded[..., max_px + dy: max_px + dy + h, max_px + dx: max_px + dx + w]


def add_camera_noise(image: np.ndarray, std_grey: float, rng: np.random.Generator) -> np.ndarray:
    """``image`` (uint8 grey levels) plus fresh white Gaussian noise of ``std_grey`` grey levels:
    float32 grey levels, clipped to [0, 255] as a camera's would be."""
    noisy = image.astype(np.float32) + rng.normal(0.0, std_grey, image.shape).astype(np.float32)
    return np.clip(noisy, 0.0, 255.0, out=noisy)


def random_gamma(image: np.ndarray, log_range: float, rng: np.random.Generator) -> np.ndarray:
    """``image`` (grey levels, 0-255) with its [0, 1] pixels raised to a gamma drawn log-uniform in
    [exp(-log_range), exp(log_range)]: float32 grey levels, black and white kept. On a thresholded
    frame down-sampled by area the grey pixels are the markers' edges, so a gamma above 1 shrinks
    the markers and one below 1 grows them, as a threshold or the lighting moving would."""
    if log_range <= 0:
        return image
    gamma = float(np.exp(rng.uniform(-log_range, log_range)))
    unit = np.asarray(image, dtype=np.float32) / 255.0
    return np.power(unit, gamma, out=unit) * 255.0


class TorchTactileDataset(Dataset):
    """``augment_noise_std``: fresh white noise (grey levels, at the model's input size) on every
    draw of every sample. Each stored frame carries one draw of its camera's noise; a model trained
    on those alone can fit them, and reads a live camera's fresh noise as force. Noise drawn anew
    each epoch teaches it to ignore the noise. ``augment_gamma``: a random gamma on every draw
    (``random_gamma``), against drift of the threshold and the lighting."""

    def __init__(self, images: np.ndarray, scaled_targets: np.ndarray, augment_shift_px: int = 0,
                 seed: int = 0, augment_noise_std: float = 0.0, augment_gamma: float = 0.0):
        if augment_noise_std < 0:
            raise ValueError(f"augment_noise_std must be >= 0 grey levels, got {augment_noise_std}")
        if augment_gamma < 0:
            raise ValueError(f"augment_gamma must be >= 0 (a log range), got {augment_gamma}")
        self.images = images
        self.targets = torch.from_numpy(np.asarray(scaled_targets, dtype=np.float32))
        self.shift = int(augment_shift_px)
        self.noise_std = float(augment_noise_std)
        self.gamma = float(augment_gamma)
        self._rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, i: int):
        image = random_shift(self.images[i], self.shift, self._rng) if self.shift else self.images[i]
        if self.gamma > 0:
            image = random_gamma(image, self.gamma, self._rng)
        if self.noise_std > 0:
            image = add_camera_noise(image, self.noise_std, self._rng)
        x = torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32) / 255.0)[None]
        return x, self.targets[i]
