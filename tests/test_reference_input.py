"""Models that read the difference from the no-contact reference frame, and ensembles of models:
the pure maths, the predictor, the node, `farm train`/`farm ensemble`/`farm eval`."""

import json
import subprocess

import cv2
import numpy as np
import pytest

from microtac_farm.common.errors import FrameError, WeightsError
from microtac_farm.node.config import ProcessingConfig, load_sensor_config
from microtac_farm.node.model.cnn import CNNArchitecture
from microtac_farm.node.model.labels import MICROTAC_LABELS
from microtac_farm.node.model.metadata import WeightsMetadata
from microtac_farm.node.model.weights import ensemble_weights, load_weights, make_untrained_weights
from microtac_farm.node.processing import model_input, reference_difference
from microtac_farm.node.sensor import VirtualSensor
from tests.helpers import PYTHON, REPO, wait_until, write_sensor_config

ARCH = CNNArchitecture(conv_filters=(4, 4, 4), dense_units=(16,), input_shape=(36, 64))
IMAGE = ProcessingConfig(size=(64, 36))


def _frames(n, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (n, 36, 64), dtype=np.uint8)


def test_reference_difference_is_half_the_signed_change_about_128():
    images, ref = _frames(3), _frames(1, seed=1)[0]
    want = np.floor(128 + (images.astype(float) - ref) / 2)
    got = reference_difference(images, ref)
    assert got.dtype == np.uint8 and np.array_equal(got, want)
    assert np.array_equal(reference_difference(images[0], ref), got[0])  # one image or a batch
    assert np.all(reference_difference(ref, ref) == 128)  # no change reads mid-grey
    with pytest.raises(ValueError, match="reference frame is 64x36 but the frames are 32x36"):
        reference_difference(images[:, :, :32], ref)
    with pytest.raises(ValueError, match="needs the no-contact reference"):
        model_input(images, "reference_difference")
    with pytest.raises(ValueError, match="'depth' is not one of"):
        model_input(images, "depth")


def test_metadata_names_the_input_and_refuses_another():
    meta = WeightsMetadata(ARCH, IMAGE, MICROTAC_LABELS, input="reference_difference")
    assert WeightsMetadata.from_dict(meta.to_dict()).input == "reference_difference"
    old = meta.to_dict()
    del old["input"]  # files written before the key read their frames
    assert WeightsMetadata.from_dict(old).input == "frame"
    with pytest.raises(ValueError, match="input 'raw' is not one of"):
        WeightsMetadata(ARCH, IMAGE, MICROTAC_LABELS, input="raw")


def _predictor(path, runtime):
    if runtime == "torch":
        from microtac_farm.node.model.torch_runtime import TorchPredictor

        return TorchPredictor(path)
    from microtac_farm.node.model.onnx_runtime import OnnxPredictor, export_onnx

    return OnnxPredictor(export_onnx(path))


@pytest.mark.parametrize("runtime", ["torch", "onnx"])
def test_a_difference_model_reads_frames_against_its_reference_and_refuses_without_one(tmp_path, runtime):
    diff = _predictor(make_untrained_weights(tmp_path / "d.pt", architecture=ARCH, image=IMAGE, seed=3,
                                             input="reference_difference"), runtime)
    plain = _predictor(make_untrained_weights(tmp_path / "f.pt", architecture=ARCH, image=IMAGE, seed=3),
                       runtime)  # the same weights, reading frames
    images, ref = _frames(4), _frames(1, seed=1)[0]
    assert diff.needs_reference and not diff.ready and plain.ready
    with pytest.raises(FrameError, match="no-contact reference frame, and it has none"):
        diff.predict(images[0])
    diff.set_reference(ref)
    assert diff.ready
    assert np.allclose(diff.predict_batch(images), plain.predict_batch(reference_difference(images, ref)),
                       atol=1e-5)
    assert diff.predict(images[1]) == pytest.approx(plain.predict(reference_difference(images[1], ref)),
                                                    abs=1e-5)
    with pytest.raises(ValueError, match="not the model's input shape"):
        diff.set_reference(ref[:, :32])


@pytest.mark.parametrize("runtime", ["torch", "onnx"])
def test_an_ensemble_predicts_the_mean_of_its_members(tmp_path, runtime):
    paths = [make_untrained_weights(tmp_path / f"m{i}.pt", architecture=ARCH, image=IMAGE, seed=i,
                                    finger="ring") for i in range(3)]
    out = ensemble_weights(paths, tmp_path / "e" / "model.pt")
    meta, state = load_weights(out)
    assert meta.architecture.members == 3 and meta.finger == "ring"
    assert [m["seed"] for m in meta.training["members"]] == [0, 1, 2]
    assert len(state) == 3 * len(load_weights(paths[0])[1])
    images = _frames(5)
    members = [_predictor(p, runtime).predict_scaled(images) for p in paths]
    assert not np.allclose(members[0], members[1])  # members differ, so the mean is a test
    assert np.allclose(_predictor(out, runtime).predict_scaled(images), np.mean(members, axis=0), atol=1e-5)


def test_ensemble_members_must_read_and_predict_alike(tmp_path):
    a = make_untrained_weights(tmp_path / "a.pt", architecture=ARCH, image=IMAGE, finger="ring")
    b = make_untrained_weights(tmp_path / "b.pt", architecture=ARCH, image=IMAGE, finger="index")
    c = make_untrained_weights(tmp_path / "c.pt", architecture=ARCH, image=IMAGE, finger="ring",
                               input="reference_difference")
    with pytest.raises(WeightsError, match="b.pt: its finger differs"):
        ensemble_weights([a, b], tmp_path / "e.pt")
    with pytest.raises(WeightsError, match="c.pt: its input differs"):
        ensemble_weights([a, c], tmp_path / "e.pt")
    with pytest.raises(WeightsError, match="at least two"):
        ensemble_weights([a], tmp_path / "e.pt")
    e = ensemble_weights([a, a], tmp_path / "e.pt")
    with pytest.raises(WeightsError, match="already an ensemble"):
        ensemble_weights([e, a], tmp_path / "e2.pt")


def test_a_node_predicts_differences_once_it_has_captured_its_reference(tmp_path, recording):
    weights = make_untrained_weights(tmp_path / "w.pt", finger="index", seed=2, input="reference_difference")
    cfg = load_sensor_config(write_sensor_config(tmp_path / "s.yaml", "index", recording, 9999, 9998,
                                                 reference=None, model={"weights": str(weights)}))
    with VirtualSensor(cfg) as s:
        r = s.read_next(-1, timeout_s=5)
        assert r["predictions"] is None and r["has_predictions"] is False  # no reference yet
        assert s.info()["model"]["ready"] is False
        ref = s.capture_reference(timeout_s=2)
        assert s.info()["model"]["ready"] is True
        assert wait_until(lambda: s.read_next(-1, timeout_s=2)["has_predictions"], timeout_s=5)
        processed = s.process(s.capture(timeout_s=2))
        direct = s.predict(processed)
    plain = make_untrained_weights(tmp_path / "f.pt", finger="index", seed=2)
    from microtac_farm.node.model.torch_runtime import TorchPredictor

    want = TorchPredictor(plain).predict(reference_difference(processed, ref))
    assert direct == pytest.approx(want, abs=1e-5)


def _lab_sensor(root, with_reference):
    from tests.test_learning import make_tiny

    for j, part in enumerate(("train", "val")):
        make_tiny(root / "s" / part, seed=j)
    if with_reference:
        cv2.imwrite(str(root / "s" / "train" / "processed_images" / "image_0.png"),
                    np.full((36, 64), 20, np.uint8))
    return root


@pytest.mark.slow
def test_farm_train_ensemble_and_eval_on_reference_differences(tmp_path):
    data = _lab_sensor(tmp_path / "data", with_reference=True)
    farm = [PYTHON, "-m", "control_pc.cli", "--log-level", "WARNING"]
    base = farm + ["train", "--strategy", "individual", "--data", str(data), "--sensors", "s",
                   "--epochs", "1", "--filters", "4,4,4", "--dense", "16", "--size", "64,36",
                   "--late-fraction", "0", "--input", "reference-difference"]
    for seed in (0, 1):
        out = subprocess.run(base + ["--seed", str(seed), "--dropout", "0.2", "--kernel", "5",
                                     "--out", str(tmp_path / f"w{seed}")],
                             capture_output=True, text=True, timeout=120, cwd=REPO)
        assert out.returncode == 0, out.stderr
    side = json.loads((tmp_path / "w0" / "individual" / "s" / "model.pt.json").read_text())["metadata"]
    assert side["input"] == "reference_difference" and side["architecture"]["dropout"] == 0.2
    assert side["architecture"]["kernel_size"] == 5
    assert side["training"]["reference"].endswith("train/processed_images/image_0.png")
    members = [str(tmp_path / f"w{s}" / "individual" / "s" / "model.pt") for s in (0, 1)]
    out = subprocess.run(farm + ["ensemble", "--members", *members, "--out",
                                 str(tmp_path / "e" / "model.pt")],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert out.returncode == 0 and (tmp_path / "e" / "model.onnx").is_file(), out.stderr
    out = subprocess.run(farm + ["eval", "--weights", str(tmp_path / "e" / "model.pt"), "--data",
                                 str(data / "s"), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert out.returncode == 0, out.stderr
    summary = json.loads(next((tmp_path / "o").glob("eval/*/summary.json")).read_text())
    assert summary["n"] == 64 and np.isfinite(summary["mae"]["z_mm"])
    bare = _lab_sensor(tmp_path / "bare", with_reference=False)
    out = subprocess.run(base + ["--data", str(bare), "--out", str(tmp_path / "wb")],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert out.returncode != 0 and "image_0.png: no such reference frame" in out.stdout + out.stderr
