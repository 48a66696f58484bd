"""The pose/force CNN, label scaling, the weights file format and the predictor."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch import nn

from microtac_farm.common.errors import WeightsError
from microtac_farm.node.config import ModelConfig, ProcessingConfig
from microtac_farm.node.model.cnn import (
    PAPER_480,
    CNNArchitecture,
    PoseForceCNN,
    feature_shapes,
    flattened_size,
    parameter_count,
)
from microtac_farm.node.model.labels import (
    MICROTAC_LABELS,
    LabelSpec,
    from_unit_range,
    output_key,
    output_keys,
    to_unit_range,
)
from microtac_farm.node.model.predictor import TorchPredictor, load_predictor
from microtac_farm.node.model.weights import (
    FORMAT,
    WeightsMetadata,
    load_model,
    load_weights,
    make_untrained_weights,
    save_weights,
)
from tests.helpers import REPO

KEYS = ("z_mm", "alpha_deg", "beta_deg", "fx_n", "fy_n", "fz_n")


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> str:
    return str(make_untrained_weights(tmp_path_factory.mktemp("w") / "index.pt", finger="index"))


def _image(seed: int = 0, shape=(135, 240)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)


# -- architecture ---------------------------------------------------------------------------------


def test_default_architecture_maps_a_135x240_image_to_six_outputs():
    net = PoseForceCNN().eval()
    with torch.no_grad():
        out = net(torch.zeros(2, 1, 135, 240))
    assert out.shape == (2, 6)
    assert flattened_size(CNNArchitecture()) == 32 * 6 * 13


def test_paper_480_has_480_kernels_and_the_same_output_shape():
    assert PAPER_480.total_kernels == 480
    assert PAPER_480.conv_filters == (120, 120, 120, 120)
    net = PoseForceCNN(PAPER_480).eval()
    with torch.no_grad():
        assert net(torch.zeros(1, 1, 135, 240)).shape == (1, 6)
    assert flattened_size(PAPER_480) == 120 * 6 * 13


@pytest.mark.parametrize("arch", [
    CNNArchitecture(),
    PAPER_480,
    CNNArchitecture(conv_filters=(4, 5, 6, 7), input_shape=(101, 77)),
    CNNArchitecture(conv_filters=(3, 3), kernel_size=5, input_shape=(30, 41)),
])
def test_computed_feature_and_flattened_sizes_equal_the_real_ones(arch):
    net = PoseForceCNN(arch).eval()
    x = torch.zeros(1, 1, *arch.input_shape)
    with torch.no_grad():
        for block, (c, h, w) in zip(net.features, feature_shapes(arch)):
            x = block(x)
            assert tuple(x.shape[1:]) == (c, h, w)
    assert x.flatten(1).shape[1] == flattened_size(arch)
    assert parameter_count(arch) == sum(p.numel() for p in net.parameters())


def test_layer_order_is_conv_batchnorm_pool_relu_then_dense_head():
    arch = CNNArchitecture(dropout=0.25)
    net = PoseForceCNN(arch)
    assert len(net.features) == 4
    for block in net.features:
        conv, bn, pool, relu = block
        assert [type(m) for m in block] == [nn.Conv2d, nn.BatchNorm2d, nn.MaxPool2d, nn.ReLU]
        assert conv.kernel_size == (3, 3) and conv.stride == (1, 1) and conv.padding == (0, 0)
        assert pool.kernel_size == 2 and bn.num_features == conv.out_channels
    layers = list(net.head)
    assert [type(m) for m in layers] == [nn.Flatten, nn.Linear, nn.ReLU, nn.Dropout,
                                         nn.Linear, nn.ReLU, nn.Dropout, nn.Linear]
    assert (layers[1].in_features, layers[1].out_features) == (flattened_size(arch), 512)
    assert (layers[4].in_features, layers[4].out_features) == (512, 512)
    assert (layers[7].in_features, layers[7].out_features) == (512, 6)
    assert layers[3].p == 0.25
    assert PoseForceCNN().head.dropout1.p == 0.0


def test_architecture_dict_round_trip_and_validation():
    arch = CNNArchitecture(conv_filters=[8, 16], dense_units=[64], dropout=0.1,
                           input_shape=[60, 80])
    assert arch.conv_filters == (8, 16) and arch.input_shape == (60, 80)
    raw = arch.to_dict()
    assert json.loads(json.dumps(raw)) == raw
    assert CNNArchitecture.from_dict(raw) == arch
    with pytest.raises(ValueError, match="unknown key"):
        CNNArchitecture.from_dict({**raw, "padding": 1})
    with pytest.raises(ValueError, match="too small"):
        CNNArchitecture(input_shape=(20, 20))
    with pytest.raises(ValueError, match="dropout"):
        CNNArchitecture(dropout=1.0)


def test_forward_rejects_a_wrong_input_shape():
    with pytest.raises(ValueError, match=r"\(1, 1, 240, 135\).*\(N, 1, 135, 240\)"):
        PoseForceCNN()(torch.zeros(1, 1, 240, 135))


# -- labels ---------------------------------------------------------------------------------------


def test_microtac_labels_are_the_papers_ranges():
    assert output_keys(MICROTAC_LABELS) == KEYS
    ranges = {output_key(s): (s.low, s.high) for s in MICROTAC_LABELS}
    assert ranges == {"z_mm": (0, 4), "alpha_deg": (-20, 20), "beta_deg": (-20, 20),
                      "fx_n": (-4, 4), "fy_n": (-4, 4), "fz_n": (0, 12)}
    assert output_key(LabelSpec("Fx", "N", -4, 4)) == "fx_n"


def test_label_scaling_hand_computed_cases():
    scaled = to_unit_range([2.0, -20.0, 20.0, 0.0, -4.0, 12.0], MICROTAC_LABELS)
    np.testing.assert_allclose(scaled, [0.0, -1.0, 1.0, 0.0, -1.0, 1.0])
    np.testing.assert_allclose(from_unit_range(np.zeros(6), MICROTAC_LABELS), [2, 0, 0, 0, 0, 6])
    z = [MICROTAC_LABELS[0]]
    assert to_unit_range([[2.0], [6.0]], z).tolist() == [[0.0], [2.0]]  # outside: not clipped


def test_label_scaling_round_trip():
    values = np.random.default_rng(1).uniform(-30, 30, (50, 6))
    back = from_unit_range(to_unit_range(values, MICROTAC_LABELS), MICROTAC_LABELS)
    np.testing.assert_allclose(back, values, rtol=0, atol=1e-12)


def test_label_scaling_rejects_a_wrong_number_of_values_and_bad_specs():
    with pytest.raises(ValueError, match=r"shape \(5,\).*6 labels"):
        to_unit_range(np.zeros(5), MICROTAC_LABELS)
    with pytest.raises(ValueError, match="greater than low"):
        LabelSpec("z", "mm", 4, 0)
    with pytest.raises(ValueError, match="share"):
        output_keys([LabelSpec("z", "mm", 0, 1), LabelSpec("Z", "MM", 0, 1)])


NODE_RUNTIME = [
    "microtac_farm.node", "microtac_farm.node.config", "microtac_farm.node.daemon", "microtac_farm.node.wire",
    "microtac_farm.node.sensor", "microtac_farm.node.reading", "microtac_farm.node.processing",
    "microtac_farm.node.sources.camera", "microtac_farm.node.sources.replay",
    "microtac_farm.node.sources.simulated", "microtac_farm.node.model.labels",
    "microtac_farm.node.model.architecture", "microtac_farm.node.model.metadata",
    "microtac_farm.node.model.predictor", "microtac_farm.node.model.onnx_runtime",
]


@pytest.mark.slow
def test_the_node_runtime_imports_neither_torch_nor_the_simulation_nor_learning():
    code = ("import sys\n"
            f"for m in {NODE_RUNTIME!r}: __import__(m)\n"
            "bad = sorted(m for m in sys.modules if m == 'torch' or m.startswith(('torch.', 'control_pc',"
            " 'microtac_farm.sim', 'microtac_farm.learning')))\n"
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.slow
def test_an_onnx_model_predicts_where_torch_cannot_be_imported():
    onnx_model = REPO / "weights" / "tactip_real" / "cr_tactip" / "model.onnx"
    code = ("import sys; sys.modules['torch'] = None\n"  # every import of torch now fails
            "import numpy as np\n"
            "from microtac_farm.node.config import ModelConfig\n"
            "from microtac_farm.node.model.predictor import load_predictor\n"
            f"p = load_predictor(ModelConfig(weights={str(onnx_model)!r}, runtime='onnx'))\n"
            "h, w = p.metadata.architecture.input_shape\n"
            "p.set_reference(np.full((h, w), 80, np.uint8))  # read by a reference-difference model\n"
            "out = p.predict(np.full((h, w), 90, np.uint8))\n"
            "assert set(out) == set(p.output_keys) and all(np.isfinite(v) for v in out.values()), out\n"
            "try:\n"
            "    load_predictor(ModelConfig(weights='w.pt', runtime='torch'))\n"
            "except ImportError:\n"
            "    pass\n"
            "else:\n"
            "    raise AssertionError('the torch runtime loaded without torch')\n")
    subprocess.run([sys.executable, "-c", code], check=True)


# -- weights file ---------------------------------------------------------------------------------


def test_save_load_round_trip_keeps_metadata_and_predictions(tmp_path, weights):
    meta, state = load_weights(weights)
    assert meta.finger == "index" and meta.training["untrained"] is True
    assert meta.labels == MICROTAC_LABELS and meta.architecture == CNNArchitecture()
    assert meta.processing() == ProcessingConfig()
    copy = save_weights(tmp_path / "copy.pt", state, dataclasses.replace(meta, sensor="copy"))
    meta2, state2 = load_weights(copy)
    assert meta2 == dataclasses.replace(meta, sensor="copy")
    assert state2.keys() == state.keys()
    assert all(torch.equal(state[k], state2[k]) for k in state)
    images = np.stack([_image(i) for i in range(3)])
    np.testing.assert_array_equal(TorchPredictor(weights).predict_batch(images),
                                  TorchPredictor(copy).predict_batch(images))
    sidecar = json.loads((tmp_path / "copy.pt.json").read_text())
    assert sidecar["format"] == FORMAT and sidecar["metadata"] == meta2.to_dict()


def test_metadata_dict_round_trip_with_a_bbox():
    meta = WeightsMetadata(CNNArchitecture(), ProcessingConfig(bbox=(1, 2, 30, 40)),
                           MICROTAC_LABELS, sensor="tactip_real/cr_tactip",
                           training={"epochs": 3, "loss": [0.5, 0.25]})
    raw = meta.to_dict()
    assert raw["image"]["bbox"] == [1, 2, 30, 40]
    back = WeightsMetadata.from_dict(json.loads(json.dumps(raw)))
    assert back == meta and back.processing().bbox == (1, 2, 30, 40)
    with pytest.raises(ValueError, match="unknown key"):
        WeightsMetadata.from_dict({**raw, "extra": 1})
    with pytest.raises(ValueError, match="input_shape"):
        WeightsMetadata(CNNArchitecture(), ProcessingConfig(size=(320, 240)), MICROTAC_LABELS)


def test_same_seed_gives_the_same_weights_and_a_different_seed_does_not(tmp_path):
    a = load_weights(make_untrained_weights(tmp_path / "a.pt", seed=3))[1]
    b = load_weights(make_untrained_weights(tmp_path / "b.pt", seed=3))[1]
    c = load_weights(make_untrained_weights(tmp_path / "c.pt", seed=4))[1]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(a["head.output.weight"], c["head.output.weight"])


def test_missing_file_raises_weights_error_naming_file_and_fix(tmp_path):
    path = tmp_path / "nope.pt"
    with pytest.raises(WeightsError, match="does not exist") as info:
        TorchPredictor(path)
    assert str(path) in str(info.value) and "model: null" in str(info.value)


@pytest.mark.parametrize("content", [b"", b"not a torch file at all" * 10, "truncated"])
def test_unreadable_files_raise_weights_error_naming_the_file(tmp_path, weights, content):
    path = tmp_path / "bad.pt"
    if content == "truncated":
        data = open(weights, "rb").read()
        content = data[: len(data) // 2]
    path.write_bytes(content)
    with pytest.raises(WeightsError, match="not a torch file") as info:
        load_weights(path)
    assert str(path) in str(info.value)


def test_foreign_torch_files_raise_weights_error(tmp_path, weights):
    bare = tmp_path / "bare.pt"
    torch.save(PoseForceCNN().state_dict(), bare)
    with pytest.raises(WeightsError, match="bare state dict") as info:
        load_weights(bare)
    assert str(bare) in str(info.value)
    other = tmp_path / "other.pt"
    torch.save({"format": "someone-else", "state_dict": {}}, other)
    with pytest.raises(WeightsError, match=f"{other}.*not a {FORMAT} file"):
        load_weights(other)
    unsafe = tmp_path / "unsafe.pt"
    torch.save({"format": FORMAT, "x": np.float64(1.0)}, unsafe)
    with pytest.raises(WeightsError, match=f"{unsafe}.*weights_only"):
        load_weights(unsafe)
    future = tmp_path / "future.pt"
    torch.save({**torch.load(weights, weights_only=True), "format_version": 99}, future)
    with pytest.raises(WeightsError, match=f"{future} has format_version 99"):
        load_weights(future)


def test_mismatched_state_dict_names_the_file_the_key_and_the_shapes(tmp_path, weights):
    payload = torch.load(weights, weights_only=True)
    payload["state_dict"]["head.dense1.weight"] = torch.zeros(512, 100)
    path = tmp_path / "mismatch.pt"
    torch.save(payload, path)
    with pytest.raises(WeightsError) as info:
        TorchPredictor(path)
    msg = str(info.value)
    assert str(path) in msg and "'head.dense1.weight'" in msg
    assert "[512, 100]" in msg and "[512, 2496]" in msg
    payload["state_dict"] = PoseForceCNN(PAPER_480).state_dict()  # metadata says DEFAULT
    torch.save(payload, path)
    with pytest.raises(WeightsError, match="features.block1.conv.weight"):
        load_weights(path)


def test_save_refuses_a_state_dict_that_does_not_fit(tmp_path):
    meta = WeightsMetadata(CNNArchitecture(), ProcessingConfig(), MICROTAC_LABELS)
    path = tmp_path / "x.pt"
    with pytest.raises(WeightsError, match=f"{path}.*not saved.*head.output.weight"):
        save_weights(path, PoseForceCNN(CNNArchitecture(n_outputs=3)).state_dict(), meta)
    assert not path.exists()


# -- predictor ------------------------------------------------------------------------------------


def test_predict_returns_the_six_keys_as_floats_equal_to_the_unscaled_raw_output(weights):
    pred = TorchPredictor(weights)
    assert pred.output_keys == KEYS and pred.input_shape == (135, 240)
    image = _image(5)
    out = pred.predict(image)
    assert tuple(out) == KEYS and all(type(v) is float for v in out.values())
    _, net = load_model(weights)
    with torch.no_grad():
        raw = net(torch.from_numpy(image).float().div(255).reshape(1, 1, 135, 240)).numpy()
    expected = from_unit_range(raw[0], MICROTAC_LABELS)
    np.testing.assert_allclose([out[k] for k in KEYS], expected, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(pred.predict_scaled(image[None])[0], raw[0], rtol=1e-6, atol=1e-6)


def test_predict_batch_matches_predict(weights):
    pred = TorchPredictor(weights)
    images = np.stack([_image(i) for i in range(4)])
    batch = pred.predict_batch(images)
    assert batch.shape == (4, 6)
    singles = np.array([[pred.predict(im)[k] for k in KEYS] for im in images])
    np.testing.assert_allclose(batch, singles, rtol=1e-5, atol=1e-5)


def test_wrong_image_shape_or_dtype_raises_value_error_naming_shapes(weights):
    pred = TorchPredictor(weights)
    with pytest.raises(ValueError, match=r"\(240, 135\).*\(135, 240\)"):
        pred.predict(_image(0, (240, 135)))
    with pytest.raises(ValueError, match="uint8"):
        pred.predict(np.zeros((135, 240), np.float32))
    with pytest.raises(ValueError, match=r"\(135, 240\).*\(N, 135, 240\)"):
        pred.predict_batch(_image(0))


def test_load_predictor_picks_the_runtime(weights):
    pred = load_predictor(ModelConfig(weights=weights, threads=0))
    assert isinstance(pred, TorchPredictor) and pred.metadata.finger == "index"
    cfg = ModelConfig(weights=weights)
    object.__setattr__(cfg, "runtime", "tensorrt")  # past the config's own check
    with pytest.raises(WeightsError, match=f"{weights}.*runtime 'tensorrt'"):
        load_predictor(cfg)
