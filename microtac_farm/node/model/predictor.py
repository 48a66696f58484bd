"""Run a trained pose/force model on processed tactile images.

``Predictor`` is the runtime-independent front: it checks images, and turns the network's
[-1, 1] outputs into physical units keyed ``z_mm, alpha_deg, beta_deg, fx_n, fy_n, fz_n``.
A model whose metadata's ``input`` is ``reference_difference`` reads each frame's difference from the
no-contact reference frame it is given (``set_reference``); until then ``ready`` is False and it
refuses to predict. A runtime only implements ``_run`` (uint8 batch -> scaled outputs): ``OnnxPredictor``
(``microtac_farm.node.model.onnx_runtime``, a sensor node's default, no torch) or ``TorchPredictor``
(``microtac_farm.node.model.torch_runtime``). ``load_predictor`` picks the runtime a ``ModelConfig`` names
and imports only that one, so importing this module never imports torch.

Example::

    import numpy as np
    from microtac_farm.node.model.predictor import TorchPredictor
    from microtac_farm.node.model.weights import make_untrained_weights
    pred = TorchPredictor(make_untrained_weights("/tmp/w.pt"))
    pred.output_keys                         # ('z_mm', 'alpha_deg', ..., 'fz_n')
    pred.predict(np.zeros((135, 240), np.uint8))   # {'z_mm': ..., 'alpha_deg': ..., 'fz_n': ...}
    pred.predict_batch(np.zeros((4, 135, 240), np.uint8)).shape  # (4, 6)
"""

from __future__ import annotations

import abc
from typing import Callable

import numpy as np

from microtac_farm.common.errors import FrameError, WeightsError
from microtac_farm.node.config import ModelConfig
from microtac_farm.node.model.labels import from_unit_range, output_keys
from microtac_farm.node.model.metadata import WeightsMetadata
from microtac_farm.node.processing.reference import model_input


class Predictor(abc.ABC):
    """Image(s) in, physical predictions out. Subclasses implement ``_run``."""

    def __init__(self, metadata: WeightsMetadata, source: str) -> None:
        self.metadata = metadata
        self.source = source  # where the model came from (the weights path), for messages
        self._keys = output_keys(metadata.labels)
        self._reference: np.ndarray | None = None

    @property
    def needs_reference(self) -> bool:
        """True for a model that reads the difference from the no-contact reference frame."""
        return self.metadata.input != "frame"

    @property
    def ready(self) -> bool:
        """False while a model that needs the reference frame has none."""
        return not self.needs_reference or self._reference is not None

    def set_reference(self, reference: np.ndarray) -> None:
        """The processed no-contact frame (uint8, the model's input shape) later frames are read
        against; a model that reads frames alone ignores it."""
        self._reference = self._check(reference, batch=False).copy()

    @property
    def output_keys(self) -> tuple[str, ...]:
        """Keys of ``predict``'s dict, in the order of ``predict_batch``'s columns."""
        return self._keys

    @property
    def input_shape(self) -> tuple[int, int]:
        """``(height, width)`` of the images the model takes."""
        return tuple(self.metadata.architecture.input_shape)  # type: ignore[return-value]

    @abc.abstractmethod
    def _run(self, images: np.ndarray) -> np.ndarray:
        """Checked uint8 ``N x H x W`` -> network outputs ``N x n_outputs`` in label scale."""

    def _check(self, images: np.ndarray, batch: bool) -> np.ndarray:
        what = "images" if batch else "image"
        if not isinstance(images, np.ndarray):
            raise ValueError(f"{what} must be a numpy array, got {type(images).__name__}")
        if images.dtype != np.uint8:
            raise ValueError(
                f"{what} has dtype {images.dtype}; the model takes uint8 (processed frames, 0..255)"
            )
        shape = tuple(images.shape[1:]) if batch else tuple(images.shape)
        if images.ndim != (3 if batch else 2) or shape != self.input_shape:
            h, w = self.input_shape
            want = f"(N, {h}, {w})" if batch else f"({h}, {w})"
            raise ValueError(
                f"{what} has shape {tuple(images.shape)}, not the model's input shape "
                f"{want} (height, width) from {self.source}; the sensor's processing must output "
                f"grey images of size [{w}, {h}] (processing.size is [width, height])"
            )
        return images

    def _input(self, images: np.ndarray) -> np.ndarray:
        if not self.needs_reference:
            return images
        reference = self._reference
        if reference is None:
            raise FrameError(f"{self.source} reads each frame's difference from the no-contact "
                             "reference frame, and it has none: capture_reference() with the "
                             "fingertip out of contact (or give the sensor config a reference:)")
        return model_input(images, self.metadata.input, reference)

    def predict_scaled(self, images: np.ndarray) -> np.ndarray:
        """Raw network outputs (label scale, about [-1, 1]) for ``N x H x W`` uint8 images."""
        return self._run(self._input(self._check(images, batch=True)))

    def predict_batch(self, images: np.ndarray) -> np.ndarray:
        """``N x H x W`` uint8 images -> ``N x n_outputs`` float64 in physical units."""
        return from_unit_range(self.predict_scaled(images), self.metadata.labels)

    def predict(self, image: np.ndarray) -> dict[str, float]:
        """One ``H x W`` uint8 image -> ``{"z_mm": ..., "fz_n": ...}`` of Python floats."""
        scaled = self._run(self._input(self._check(image, batch=False)[None]))
        values = from_unit_range(scaled[0], self.metadata.labels)
        return dict(zip(self._keys, values.tolist()))


def _torch(cfg: ModelConfig) -> Predictor:
    from microtac_farm.node.model.torch_runtime import TorchPredictor

    return TorchPredictor(cfg.weights, device=cfg.device, threads=cfg.threads)


def _onnx(cfg: ModelConfig) -> Predictor:
    from microtac_farm.node.model.onnx_runtime import OnnxPredictor, onnx_for

    return OnnxPredictor(onnx_for(cfg.weights), threads=cfg.threads)


#: Runtime name -> factory(model_cfg).
RUNTIMES: dict[str, Callable[[ModelConfig], Predictor]] = {
    "torch": _torch,
    "onnx": _onnx,
}


def load_predictor(model_cfg: ModelConfig) -> Predictor:
    """The predictor for a sensor config's ``model:`` section.

    >>> from microtac_farm.node.model.weights import make_untrained_weights
    >>> import tempfile, os
    >>> w = make_untrained_weights(os.path.join(tempfile.mkdtemp(), "w.pt"))
    >>> load_predictor(ModelConfig(weights=str(w))).output_keys[-1]
    'fz_n'
    """
    factory = RUNTIMES.get(model_cfg.runtime)
    if factory is None:
        raise WeightsError(
            f"weights file {model_cfg.weights}: runtime {model_cfg.runtime!r} is not available; "
            f"model.runtime must be one of {sorted(RUNTIMES)}"
        )
    return factory(model_cfg)


def __getattr__(name: str):
    """``TorchPredictor`` is importable from here as before, loading torch only when asked for."""
    if name == "TorchPredictor":
        from microtac_farm.node.model.torch_runtime import TorchPredictor

        return TorchPredictor
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
