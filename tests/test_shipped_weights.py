"""The shipped real-TacTip models load, agree with their ONNX export, and beat the lab's baseline."""

import json

import numpy as np
import pytest

from microtac_farm.learning.datasets import load_dataset
from microtac_farm.learning.evaluate import evaluate
from microtac_farm.model.onnx_runtime import OnnxPredictor
from microtac_farm.model.predictor import TorchPredictor
from tests.conftest import REPO, TACTIP_REAL

WEIGHTS = REPO / "weights" / "tactip_real"
# the lab's simple_cnn on its validation sets (../shared/data/tactip_real/README.md)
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
    images = np.random.default_rng(0).integers(0, 256, (4, *torch_pred.input_shape), dtype=np.uint8)
    assert np.abs(torch_pred.predict_batch(images) - onnx_pred.predict_batch(images)).max() < 1e-4
    meta = json.loads((WEIGHTS / sensor / "model.pt.json").read_text())
    assert meta["metadata"]["sensor"] == sensor


@pytest.mark.skipif(not TACTIP_REAL.is_dir(), reason=f"real TacTip data not at {TACTIP_REAL}")
@pytest.mark.parametrize("sensor", sorted(LAB_MAE))
def test_shipped_model_is_at_or_below_the_labs_mae_on_real_frames(sensor):
    pred = TorchPredictor(WEIGHTS / sensor / "model.pt")
    # the whole validation set, as the lab scored its baseline: franka_tactip_1's frames differ by
    # half (shear errors about 3x larger below image 3000 than above it), so no subset will do
    ds = load_dataset(TACTIP_REAL / sensor / "val", "tactip_real", pred.metadata.processing())
    mae = evaluate(pred, ds).mae
    for key, lab in LAB_MAE[sensor].items():
        assert mae[key] <= lab, (key, mae[key], lab)
