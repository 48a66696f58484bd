"""VirtualSensor without any network: the four stages and the control-loop call."""

import numpy as np
import pytest

from microtac_farm.common.errors import ConfigError, NoPredictionsError
from microtac_farm.node.config import load_sensor_config
from microtac_farm.node.sensor import VirtualSensor, image_from_payload
from tests.helpers import write_sensor_config


@pytest.fixture
def sensor(tmp_path, recording):
    cfg = load_sensor_config(write_sensor_config(tmp_path / "s.yaml", "index", recording, 9999, 9998))
    with VirtualSensor(cfg) as s:
        yield s


def test_stages_one_by_one(sensor):
    frame = sensor.capture(timeout_s=2)
    processed = sensor.process(frame)
    assert processed.shape == (135, 240)
    assert 0.0 < sensor.similarity(processed) <= 1.0
    with pytest.raises(NoPredictionsError, match="no model"):
        sensor.predict(processed)


def test_control_loop_call_returns_plain_types_and_no_forces(sensor):
    r = sensor.read_next(-1, timeout_s=2)
    assert r["finger"] == "index"
    assert type(r["frame_index"]) is int and type(r["capture_time_s"]) is float
    assert type(r["ssim"]) is float and r["node_time_s"] >= r["capture_time_s"]
    assert r["predictions"] is None and r["has_predictions"] is False
    nxt = sensor.read_next(r["frame_index"], timeout_s=2)
    assert nxt["frame_index"] > r["frame_index"]
    assert sensor.read_next(10**9, timeout_s=0.05) is None


def test_reference_frame_scores_one(sensor):
    ref = image_from_payload(sensor.image("reference"))
    assert sensor.similarity(ref) == pytest.approx(1.0)


def test_images_only_on_request_as_bytes_with_shape(sensor):
    sensor.read_next(-1, timeout_s=2)
    raw = sensor.image("raw")
    assert isinstance(raw["data"], bytes) and raw["shape"] == [180, 320, 3]
    assert image_from_payload(sensor.image("processed")).shape == (135, 240)
    with pytest.raises(ValueError, match="stage"):
        sensor.image("thermal")


def test_missing_reference_is_named(tmp_path, recording):
    p = write_sensor_config(tmp_path / "s.yaml", "ring", recording, 9999, 9998,
                            reference=str(tmp_path / "nope.png"))
    with pytest.raises(ConfigError, match="nope.png"):
        VirtualSensor(load_sensor_config(p))


def test_info_reports_source_and_stage_timings(sensor):
    last = -1
    for _ in range(5):  # five distinct readings: a loaded machine may skip frames between calls
        last = sensor.read_next(last, timeout_s=2)["frame_index"]
    info = sensor.info()
    assert info["finger"] == "index" and info["has_model"] is False and info["has_reference"]
    assert info["stages"]["process"]["n"] >= 5
    assert np.isfinite(info["stages"]["ssim"]["p50_ms"])


def _with_model(tmp_path, recording, finger="index", weights_finger="index", size=(240, 135),
                runtime="torch"):
    from microtac_farm.node.model.weights import make_untrained_weights

    weights = make_untrained_weights(tmp_path / "w.pt", finger=weights_finger)
    if runtime == "onnx":
        from microtac_farm.node.model.onnx_runtime import export_onnx

        weights = export_onnx(weights)
    cfg = write_sensor_config(tmp_path / "s.yaml", finger, recording, 9999, 9998,
                              model={"weights": str(weights), "runtime": runtime},
                              processing={"size": list(size)})
    return load_sensor_config(cfg)


@pytest.mark.parametrize("runtime", ["torch", "onnx"])
def test_node_with_weights_predicts_six_named_values_in_physical_units(tmp_path, recording, runtime):
    with VirtualSensor(_with_model(tmp_path, recording, runtime=runtime)) as s:
        r = s.read_next(-1, timeout_s=5)
        direct = s.predict(s.process(s.capture(timeout_s=2)))
    keys = ["z_mm", "alpha_deg", "beta_deg", "fx_n", "fy_n", "fz_n"]
    assert list(r["predictions"]) == keys and list(direct) == keys
    assert all(type(v) is float for v in r["predictions"].values())
    assert r["has_predictions"] is True


def test_weights_for_another_finger_are_refused(tmp_path, recording):
    from microtac_farm.common.errors import WeightsError

    with pytest.raises(WeightsError, match="trained for the 'thumb' fingertip"):
        VirtualSensor(_with_model(tmp_path, recording, weights_finger="thumb"))


def test_weights_for_other_image_sizes_are_refused(tmp_path, recording):
    from microtac_farm.common.errors import WeightsError

    with pytest.raises(WeightsError, match="differently processed"):
        VirtualSensor(_with_model(tmp_path, recording, size=(120, 68)))
