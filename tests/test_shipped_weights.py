"""The shipped real-TacTip models load, agree with their ONNX export, and beat the lab's baseline."""

import json

import numpy as np
import pytest

from microtac_farm.common.recordings import load_frame
from microtac_farm.learning.datasets import load_dataset
from microtac_farm.learning.evaluate import evaluate
from microtac_farm.node.model.onnx_runtime import OnnxPredictor
from microtac_farm.node.model.predictor import TorchPredictor
from microtac_farm.node.processing import process_frame
from tests.helpers import REAL_DATA_SKIP_REASON, REPO, TACTIP_REAL

WEIGHTS = REPO / "weights" / "tactip_real"
# the lab's simple_cnn on its validation sets (the data's README.md)
LAB_MAE = {
    "cr_tactip": {"z_mm": 0.127, "rx_deg": 1.09, "ry_deg": 1.07, "shear_x_mm": 0.72, "shear_y_mm": 0.69},
    "franka_tactip_1": {"z_mm": 0.168, "rx_deg": 1.36, "ry_deg": 1.43, "shear_x_mm": 0.55,
                        "shear_y_mm": 0.55},
}


@pytest.mark.parametrize("sensor", sorted(LAB_MAE))
def test_shipped_model_loads_with_its_metadata_and_onnx_twin(sensor):
    path = WEIGHTS / sensor / "model.pt"
    torch_pred, onnx_pred = TorchPredictor(path), OnnxPredictor(path.with_suffix(".onnx"))
    assert torch_pred.output_keys == tuple(LAB_MAE[sensor])
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (4, *torch_pred.input_shape), dtype=np.uint8)
    if torch_pred.needs_reference:  # the comparison holds against any reference frame
        reference = rng.integers(0, 256, torch_pred.input_shape, dtype=np.uint8)
        torch_pred.set_reference(reference)
        onnx_pred.set_reference(reference)
    assert np.abs(torch_pred.predict_batch(images) - onnx_pred.predict_batch(images)).max() < 1e-4
    meta = json.loads((WEIGHTS / sensor / "model.pt.json").read_text())
    assert meta["metadata"]["sensor"] == sensor


@pytest.mark.skipif(not TACTIP_REAL.is_dir(), reason=REAL_DATA_SKIP_REASON)
@pytest.mark.parametrize("sensor", sorted(LAB_MAE))
def test_shipped_model_is_at_or_below_the_labs_mae_on_real_frames(sensor):
    pred = TorchPredictor(WEIGHTS / sensor / "model.pt")
    # the whole validation set, as the lab scored its baseline: franka_tactip_1's frames are
    # numbered by depth and its shear error falls fivefold with depth, so no subset will do
    ds = load_dataset(TACTIP_REAL / sensor / "val", "tactip_real", pred.metadata.processing())
    if pred.needs_reference:  # the sensor's no-contact frame, from its collection
        reference = load_frame(TACTIP_REAL / sensor / "train" / "processed_images" / "image_0.png")
        pred.set_reference(process_frame(reference, pred.metadata.processing()))
    mae = evaluate(pred, ds).mae
    for key, lab in LAB_MAE[sensor].items():
        assert mae[key] <= lab, (key, mae[key], lab)


# ---- the five simulated microTac fingertips ---------------------------------------------------
from microtac_farm import FINGERS  # noqa: E402
from microtac_farm.node.config import load_sensor_config  # noqa: E402
from microtac_farm.node.model.onnx_runtime import onnx_for  # noqa: E402

MICROTAC_TEST = REPO / "tests" / "data" / "microtac_test"  # 40 frames of each test set (160x90)


@pytest.mark.parametrize("finger", FINGERS)
def test_fingertip_model_is_what_the_nodes_load_by_default(finger):
    weights = REPO / "weights" / finger / "model.pt"
    pred = TorchPredictor(weights)
    assert pred.metadata.finger == finger
    assert pred.output_keys == ("z_mm", "alpha_deg", "beta_deg", "fx_n", "fy_n", "fz_n")
    for folder in ("sensors", "sensors/live"):
        cfg = load_sensor_config(REPO / "configs" / folder / f"{finger}.yaml")
        assert cfg.model is not None and cfg.model.weights == str(weights.resolve())
        diffs = pred.metadata.processing_differences(cfg.processing)
        assert not {k: v for k, v in diffs.items() if k != "bbox" and list(v[0] or []) != list(v[1] or [])}


@pytest.mark.parametrize("finger", FINGERS)
def test_fingertip_onnx_export_agrees_with_pytorch(finger, tmp_path, monkeypatch):
    monkeypatch.setenv("MICROTAC_CACHE", str(tmp_path))
    weights = REPO / "weights" / finger / "model.pt"
    torch_pred, onnx_pred = TorchPredictor(weights), OnnxPredictor(onnx_for(weights))
    images = np.random.default_rng(1).integers(0, 256, (8, *torch_pred.input_shape), dtype=np.uint8)
    assert np.abs(torch_pred.predict_batch(images) - onnx_pred.predict_batch(images)).max() < 1e-4
    assert onnx_for(weights) == onnx_pred.weights_path  # cached: exported once


@pytest.mark.parametrize("finger", FINGERS)
def test_fingertip_model_predicts_its_held_out_test_frames(finger):
    pred = TorchPredictor(REPO / "weights" / finger / "model.pt")
    ds = load_dataset(MICROTAC_TEST / finger, "microtac", pred.metadata.processing(), progress=False)
    scores = evaluate(pred, ds)
    for i, key in enumerate(scores.keys):
        truth, guess = scores.targets[:, i], scores.predictions[:, i]
        r2 = 1 - np.sum((truth - guess) ** 2) / np.sum((truth - truth.mean()) ** 2)
        assert r2 > 0.9, (key, r2, scores.mae[key])
