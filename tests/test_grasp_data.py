"""Grasp-range training frames (microtac_farm.sim.grasp_data) and the fine-tuning that uses them."""

import csv
import json

import numpy as np
import pytest

from microtac_farm import FINGERS
from microtac_farm.learning.datasets import load_dataset
from microtac_farm.learning.finetune import finetune_sensor
from microtac_farm.learning.training import TrainConfig
from microtac_farm.node.model.weights import load_weights
from microtac_farm.sim.grasp_data import collect, collect_slice, state_box
from microtac_farm.sim.twin import ContactPose, solve_contact
from microtac_farm.sim.world.params import load_world_params
from microtac_farm.sim.world.world import World
from tests.helpers import REPO

pytestmark = pytest.mark.slow  # its fixture runs lock-step grasps; the tests run models or training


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
                             tmp_path / "model.pt", TrainConfig(epochs=1, threads=1, early_stop_patience=1,
                                                                augment_shift_px=0))
    old_meta, _ = load_weights(REPO / "weights" / "index" / "model.pt")
    meta, state = load_weights(tmp_path / "model.pt")
    assert meta.labels == old_meta.labels and meta.architecture == old_meta.architecture
    assert meta.training["stages"][-1].startswith("grasp range")
    assert meta.training["finetune"]["config"]["augment_shift_px"] == 0  # recorded with the weights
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


def test_slice_frames_span_the_grasp_states_with_shear_independent_of_depth(grasp_frames, tmp_path):
    states, _ = grasp_frames
    counts = collect_slice(tmp_path, 60, states, seed=3)
    assert counts == {f: 60 for f in FINGERS}
    world = World(load_world_params())
    for f in FINGERS:
        grasp = list(csv.DictReader(open(states / f / "targets.csv")))
        gz = np.array([float(r["pose_z"]) for r in grasp])
        gy = np.array([float(r["shear_y"]) for r in grasp])
        rows = list(csv.DictReader(open(tmp_path / f / "targets.csv")))
        assert len(rows) == 60 == len(list((tmp_path / f / "processed_images").glob("image_*.png")))
        z = np.array([float(r["pose_z"]) for r in rows])
        y = np.array([float(r["shear_y"]) for r in rows])
        # the box the grasps spanned, and a margin; the fingertip's mount tilt; no x-shear
        box = state_box(states, f)
        assert box["z_mm"][0] <= gz.min() and gz.max() <= box["z_mm"][1]
        assert box["y_mm"][0] <= gy.min() and gy.max() <= box["y_mm"][1]
        assert np.all((z >= box["z_mm"][0]) & (z <= box["z_mm"][1]))
        assert np.all((y >= box["y_mm"][0]) & (y <= box["y_mm"][1]))
        tilt = world.params.surface_tilt_deg[f]
        assert {float(r["pose_Rx"]) for r in rows} == {tilt[0]}
        assert {float(r["pose_Ry"]) for r in rows} == {tilt[1]}
        assert {float(r["shear_x"]) for r in rows} == {0.0}
        assert abs(np.corrcoef(z, y)[0, 1]) < 0.4  # drawn independently (the grasps' are correlated)
        # labelled by the contact law the world solves
        for r in rows[:5]:
            c = solve_contact(ContactPose(float(r["pose_z"]), tilt[0], tilt[1], 0.0, float(r["shear_y"])),
                              world.contact_params)
            assert float(r["fy_n"]) == pytest.approx(c.fy_n, abs=1e-5)
            assert float(r["fz_n"]) == pytest.approx(c.fz_n, abs=1e-5)
    with pytest.raises(FileNotFoundError, match="no grasp frames for thumb"):
        state_box(tmp_path / "nowhere", "thumb")
