"""The PyTorch runtime of ``Predictor`` (for training machines and tools; a node runs ONNX).

Example::

    from microtac_farm.node.model.torch_runtime import TorchPredictor
    pred = TorchPredictor("weights/index/model.pt")
    pred.predict(image_90x160_uint8)  # {'z_mm': ..., 'fz_n': ...}
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from microtac_farm.common.errors import ConfigError, WeightsError
from microtac_farm.node.model.cnn import build_network
from microtac_farm.node.model.predictor import Predictor
from microtac_farm.node.model.weights import load_weights


class TorchPredictor(Predictor):
    """PyTorch runtime: loads ``weights_path`` at construction (``WeightsError`` if unusable).

    ``threads`` > 0 sets ``torch.set_num_threads`` (process-wide); 0 or less leaves it alone.
    """

    def __init__(self, weights_path: str | os.PathLike, device: str = "cpu",
                 threads: int = 1) -> None:
        path = Path(weights_path)
        metadata, state_dict = load_weights(path)
        super().__init__(metadata, f"weights file {path}")
        self.weights_path = path
        if threads > 0:
            torch.set_num_threads(threads)
        try:
            self.device = torch.device(device)
        except RuntimeError as exc:
            raise ConfigError(f"model device {device!r} is not a torch device ({exc}); "
                              "use cpu, cuda or cuda:N") from exc
        net = build_network(metadata.architecture)
        try:
            net.load_state_dict(state_dict, strict=True)
        except RuntimeError as exc:  # load_weights checked keys and shapes; this is a backstop
            raise WeightsError(f"weights file {path}: cannot load the state dict: {exc}") from exc
        try:
            self.model = net.to(self.device).eval()
        except (RuntimeError, AssertionError) as exc:
            raise ConfigError(f"model device {device!r} is not usable here ({exc}); "
                              "set model.device: cpu in the sensor config") from exc

    def _run(self, images: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(images)).to(self.device)
            x = x.unsqueeze(1).float().div_(255.0)
            return self.model(x).to("cpu", torch.float64).numpy()

    def __repr__(self) -> str:
        return (f"TorchPredictor({str(self.weights_path)!r}, device={str(self.device)!r}, "
                f"finger={self.metadata.finger!r})")
