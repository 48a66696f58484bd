"""What a model reads: the processed frame itself, or its difference from the no-contact reference.

A model's metadata names its input (``WeightsMetadata.input``):

- ``frame``: the processed frame (the paper's);
- ``reference_difference``: ``128 + (frame - reference) / 2`` as uint8, the change from the
  sensor's no-contact reference frame with both signs kept. The reference is the node's own
  (``capture_reference()`` before a grasp, or ``reference:`` in its config), so a model trained on
  differences reads what contact moved, not the sensor's rest state.

>>> import numpy as np
>>> frame, ref = np.array([[0, 255]], np.uint8), np.array([[255, 0]], np.uint8)
>>> model_input(frame, "reference_difference", ref).tolist()
[[0, 255]]
>>> model_input(frame, "frame").tolist()
[[0, 255]]
"""

from __future__ import annotations

from typing import Optional

import numpy as np

INPUTS = ("frame", "reference_difference")


def reference_difference(images: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``128 + (image - reference) / 2``, rounded down and clipped to uint8, for one image or a batch
    (``reference`` is one ``H x W`` image)."""
    if images.shape[-2:] != reference.shape:
        raise ValueError(f"the reference frame is {reference.shape[1]}x{reference.shape[0]} but the"
                         f" frames are {images.shape[-1]}x{images.shape[-2]} (width x height)")
    diff = (images.astype(np.int16) - reference.astype(np.int16)) // 2 + 128
    return np.clip(diff, 0, 255).astype(np.uint8)


def model_input(images: np.ndarray, kind: str, reference: Optional[np.ndarray] = None) -> np.ndarray:
    """Processed uint8 frame(s) -> what a model whose ``input`` is ``kind`` reads."""
    if kind == "frame":
        return images
    if kind == "reference_difference":
        if reference is None:
            raise ValueError("a reference_difference model needs the no-contact reference frame")
        return reference_difference(images, reference)
    raise ValueError(f"model input {kind!r} is not one of {list(INPUTS)}")
