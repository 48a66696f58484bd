"""Grasp-range training frames (control_pc.experiments.grasp_data) and the fine-tuning that uses them."""

import csv
import json

import numpy as np
import pytest
from conftest import REPO

from control_pc.experiments.grasp_data import collect
from microtac_farm import FINGERS
from microtac_farm.learning.datasets import load_dataset
from microtac_farm.learning.finetune import finetune_sensor
from microtac_farm.learning.training import TrainConfig
from microtac_farm.model.weights import load_weights


@pytest.fixture(scope="module")
def grasp_frames(tmp_path_factory):
    out = tmp_path_factory.mktemp("grasp")
    counts = collect(out, trials=1, seed=7, every=12)
    return out, counts


def test_grasp_frames_are_labelled_by_the_contacts_that_rendered_them(grasp_frames):
    out, counts = grasp_frames
    for f in FINGERS:
        rows = list(csv.DictReader(open(out / f / "targets.csv")))
        assert len(rows) == counts[f] > 10
        assert len(list((out / f / "processed_images").glob("image_*.png"))) == len(rows)
        fz = np.array([float(r["fz_n"]) for r in rows])
        fy = np.array([float(r["fy_n"]) for r in rows])
        assert np.all(fz > 0) and fz.max() < 12.0  # held: every saved frame is in contact
        assert np.all(np.abs(fy) <= 0.8 * fz + 1e-9)  # shear within friction (0.6, at most +30%)
        assert json.loads((out / f / "collect_params.json").read_text())["sensor"] == f
    ds = load_dataset(out / "index", "microtac")
    assert len(ds) == counts["index"] and np.isfinite(ds.targets).all()


def test_finetune_keeps_the_models_labels_and_records_the_stage(grasp_frames, tmp_path):
    out, _ = grasp_frames
    base = REPO / "tests" / "data" / "microtac_test" / "index"
    result = finetune_sensor(REPO / "weights" / "index" / "model.pt", out / "index", base, base,
                             tmp_path / "model.pt", TrainConfig(epochs=1, threads=1, early_stop_patience=1))
    old_meta, _ = load_weights(REPO / "weights" / "index" / "model.pt")
    meta, state = load_weights(tmp_path / "model.pt")
    assert meta.labels == old_meta.labels and meta.architecture == old_meta.architecture
    assert meta.training["stages"][-1].startswith("grasp range")
    assert set(result["after"]["grasp"]) == {"z_mm", "alpha_deg", "beta_deg", "fx_n", "fy_n", "fz_n"}
    assert all(np.isfinite(v) for v in result["after"]["base"].values())


def test_grasp_frames_under_the_models_own_control(tmp_path):
    counts = collect(tmp_path, trials=1, seed=11, every=30, control="models")
    params = json.loads((tmp_path / "index" / "collect_params.json").read_text())
    assert params["control"] == "models" and counts["thumb"] > 5
    ticks = list(csv.DictReader(open(tmp_path / "ticks.csv")))
    held = [r for r in ticks if r["phase"] == "after" and r["fy_sum_n"] and r["true_fy_sum_n"]]
    # the loop acted on the models' predictions, not on the true forces the frames are labelled with
    assert held and any(abs(float(r["fy_sum_n"]) - float(r["true_fy_sum_n"])) > 1e-3 for r in held)
    with pytest.raises(ValueError, match="control"):
        collect(tmp_path / "bad", trials=1, control="truth")
