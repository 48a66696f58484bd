"""ONNX export and the ONNX Runtime predictor: same predictions as PyTorch, metadata carried along."""

import numpy as np
import pytest

from microtac_farm.common.errors import WeightsError
from microtac_farm.node.config import ModelConfig
from microtac_farm.node.model.onnx_runtime import OnnxPredictor, export_onnx
from microtac_farm.node.model.predictor import TorchPredictor, load_predictor
from microtac_farm.node.model.weights import make_untrained_weights


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("onnx")
    weights = make_untrained_weights(folder / "model.pt", finger="ring", seed=3)
    return weights, export_onnx(weights)


def test_onnx_predictions_equal_torch_within_1e4(exported):
    weights, onnx_path = exported
    torch_pred, onnx_pred = TorchPredictor(weights), OnnxPredictor(onnx_path)
    images = np.random.default_rng(0).integers(0, 256, (8, 135, 240), dtype=np.uint8)
    a, b = torch_pred.predict_batch(images), onnx_pred.predict_batch(images)
    assert np.abs(a - b).max() < 1e-4
    assert onnx_pred.predict(images[0]).keys() == torch_pred.predict(images[0]).keys()


def test_onnx_file_carries_the_metadata(exported):
    _weights, onnx_path = exported
    pred = load_predictor(ModelConfig(weights=str(onnx_path), runtime="onnx"))
    assert isinstance(pred, OnnxPredictor)
    assert pred.metadata.finger == "ring" and pred.output_keys[-1] == "fz_n"


def test_missing_or_foreign_onnx_files_are_named(tmp_path):
    with pytest.raises(WeightsError, match="nope.onnx"):
        OnnxPredictor(tmp_path / "nope.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(WeightsError, match="bad.onnx"):
        OnnxPredictor(bad)
