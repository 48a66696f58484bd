"""The torch side of a dataset: images as float tensors in [0, 1], random-shift augmentation."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset


def random_shift(image: np.ndarray, max_px: int, rng: np.random.Generator) -> np.ndarray:
    """Shift by up to ``max_px`` in x and y, filling the uncovered border with the edge values
    (a camera that sat a little differently; the edges of these frames are dark skin)."""
    if max_px <= 0:
        return image
    dx, dy = rng.integers(-max_px, max_px + 1, size=2)
    padded = np.pad(image, max_px, mode="edge")
    h, w = image.shape
    return padded[max_px + dy: max_px + dy + h, max_px + dx: max_px + dx + w]


class TorchTactileDataset(Dataset):
    def __init__(self, images: np.ndarray, scaled_targets: np.ndarray, augment_shift_px: int = 0,
                 seed: int = 0):
        self.images = images
        self.targets = torch.from_numpy(np.asarray(scaled_targets, dtype=np.float32))
        self.shift = int(augment_shift_px)
        self._rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, i: int):
        image = random_shift(self.images[i], self.shift, self._rng) if self.shift else self.images[i]
        x = torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32) / 255.0)[None]
        return x, self.targets[i]
