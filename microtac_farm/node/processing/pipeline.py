"""The sensor node's image pipeline as pure functions of an image and a ``ProcessingConfig``.

Order, as in the lab's tactile image processing: grayscale -> crop box -> adaptive threshold ->
circular mask -> resize (bilinear to 240x135 by default).

Example::

    from microtac_farm.node.config import ProcessingConfig
    from microtac_farm.node.processing import process_frame
    small = process_frame(frame_bgr_1280x720, ProcessingConfig(bbox=(160, 0, 1120, 540)))
    small.shape  # (135, 240), uint8
"""

from __future__ import annotations

import cv2
import numpy as np

from microtac_farm.node.config import ProcessingConfig

_CV_INTERPOLATION = {
    "bilinear": cv2.INTER_LINEAR,
    "area": cv2.INTER_AREA,
    "nearest": cv2.INTER_NEAREST,
    "bicubic": cv2.INTER_CUBIC,
}


def to_gray(image: np.ndarray) -> np.ndarray:
    """BGR (OpenCV's order), BGRA or already-grey image -> 2-D uint8 grey."""
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 1:
        return image[:, :, 0]
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    raise ValueError(f"cannot convert an image of shape {image.shape} to grey")


def crop(image: np.ndarray, bbox: tuple[int, int, int, int]) -> np.ndarray:
    """Crop to ``[x0, y0, x1, y1]`` (pixels, x1/y1 exclusive); the box must lie inside the image."""
    x0, y0, x1, y1 = bbox
    h, w = image.shape[:2]
    if x1 > w or y1 > h:
        raise ValueError(f"crop box {list(bbox)} lies outside the {w}x{h} frame")
    return image[y0:y1, x0:x1]


def adaptive_threshold(gray: np.ndarray, block_size: int, c: float) -> np.ndarray:
    """The lab's binarisation: Gaussian-weighted local mean, binary output 0/255."""
    return cv2.adaptiveThreshold(
        gray, 255, cv2.ADAPTIVE_THRESH_GAUSSIAN_C, cv2.THRESH_BINARY, int(block_size), float(c)
    )


def circle_mask(image: np.ndarray, radius_px: float) -> np.ndarray:
    """Zero every pixel farther than ``radius_px`` from the image centre."""
    h, w = image.shape[:2]
    yy, xx = np.ogrid[:h, :w]
    outside = (xx - (w - 1) / 2.0) ** 2 + (yy - (h - 1) / 2.0) ** 2 > radius_px**2
    out = image.copy()
    out[outside] = 0
    return out


def resize(image: np.ndarray, size: tuple[int, int], interpolation: str = "bilinear") -> np.ndarray:
    """Resize to ``size`` = (width, height)."""
    if (image.shape[1], image.shape[0]) == tuple(size):
        return image
    return cv2.resize(image, tuple(int(s) for s in size), interpolation=_CV_INTERPOLATION[interpolation])


def process_frame(image: np.ndarray, params: ProcessingConfig) -> np.ndarray:
    """Run the whole pipeline; returns a C-contiguous uint8 image of shape (height, width)."""
    if image.dtype != np.uint8:
        raise ValueError(f"frames must be uint8, got {image.dtype}")
    out = to_gray(image) if params.gray else image
    if params.bbox is not None:
        out = crop(out, params.bbox)
    if params.threshold is not None:
        out = adaptive_threshold(np.ascontiguousarray(out), *params.threshold)
    if params.circle_mask_radius is not None:
        out = circle_mask(out, params.circle_mask_radius)
    out = resize(out, params.size, params.interpolation)
    return np.ascontiguousarray(out)
