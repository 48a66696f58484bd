"""The data-collection protocol: filtering, poses, labels vs the twin's truth, lab layout, resume, CLI."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from microtac_farm.common.errors import ConfigError
from microtac_farm.common.recordings import load_frame, read_recording
from microtac_farm.sim.collection.datasets import build_datasets, run_collection, split_indices
from microtac_farm.sim.collection.filtering import (
    FilterParams,
    butter_lowpass,
    filter_tap,
    interpolate_at,
    moving_average,
)
from microtac_farm.sim.collection.interfaces import ClockSync, CollectionError
from microtac_farm.sim.collection.protocol import (
    POSE_KEYS,
    PoseRanges,
    TapParams,
    collect_sample,
    draw_pose,
    iter_samples,
)
from microtac_farm.sim.collection.simulated import SimulatedRig
from microtac_farm.sim.collection.writer import ResumeMismatchError, params_diff

REPO = Path(__file__).resolve().parents[1]


def _rows(folder: Path) -> list[dict]:
    with open(folder / "targets.csv", newline="") as fh:
        return list(csv.DictReader(fh))


# -- filtering ----------------------------------------------------------------------------------
def test_moving_average_equals_hand_computation():
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    assert moving_average(x, 3).tolist() == pytest.approx([1.0, 1.5, 2.0, 3.0, 4.0, 5.0])
    two = moving_average(np.stack([x, 10 * x], axis=1), 2)
    assert two[:, 1].tolist() == pytest.approx([10.0, 15.0, 25.0, 35.0, 45.0, 55.0])
    assert moving_average(x, 50).tolist() == pytest.approx(np.cumsum(x) / np.arange(1, 7))


def test_filter_reduces_noise_and_keeps_the_step():
    fs = 1000.0
    t = np.arange(0, 1.5, 1 / fs)
    clean = np.where(t >= 0.5, 2.0, 0.0)
    noisy = clean + np.random.default_rng(0).normal(0, 0.1, t.size)
    y = filter_tap(noisy[:, None], fs, FilterParams())[:, 0]
    flat = (np.abs(t - 0.5) > 0.2) & (t > 0.1) & (t < 1.4)
    assert np.std((y - clean)[flat]) < np.std((noisy - clean)[flat]) / 5
    assert abs(y[(t > 0.8) & (t < 1.2)].mean() - 2.0) < 0.01
    assert abs(y[(t > 0.1) & (t < 0.3)].mean()) < 0.01
    assert y[t >= 0.65][0] > 1.9 and y[t >= 0.4][0] < 0.1  # the step stays a step


def test_butterworth_rejects_cutoff_above_nyquist():
    with pytest.raises(ConfigError, match="cutoff"):
        butter_lowpass(np.ones(100), 100.0, 60.0, 2)
    with pytest.raises(ConfigError):
        FilterParams(moving_average_n=0)


def test_interpolation_and_clock_sync():
    assert interpolate_at(0.25, np.array([0.0, 1.0]), np.array([[0.0], [4.0]])).tolist() == [1.0]
    sync = ClockSync(host_s=(0.0, 10.0), device_s=(100.0, 100.0 + 10.0 * (1 + 40e-6)))
    assert sync.to_host(100.0 + 5.0 * (1 + 40e-6)) == pytest.approx(5.0, abs=1e-9)


# -- poses --------------------------------------------------------------------------------------
def test_poses_within_the_paper_ranges_and_reproducible():
    ranges = PoseRanges()
    poses = np.array([draw_pose(4, i).as_array() for i in range(1, 501)])
    for j, key in enumerate(POSE_KEYS):
        lo, hi = getattr(ranges, key)
        assert poses[:, j].min() >= lo and poses[:, j].max() <= hi
        assert poses[:, j].max() - poses[:, j].min() > 0.9 * (hi - lo)  # spread over the range
    assert ranges.z_mm == (0.25, 4.0) and ranges.x_mm == (-2.0, 2.0) and ranges.alpha_deg == (-20.0, 20.0)
    assert draw_pose(4, 17) == draw_pose(4, 17)  # whatever was drawn before
    assert draw_pose(4, 17) != draw_pose(5, 17)
    with pytest.raises(ConfigError, match="z_mm"):
        PoseRanges(z_mm=(0.0, 4.0))


# -- the protocol on the simulated rig ---------------------------------------------------------
def test_labels_match_the_twins_truth():
    sim = SimulatedRig("middle", seed=2)
    rig = sim.as_rig()
    rig.ft.start()
    rig.camera.start()
    samples = list(iter_samples(rig, 2, range(1, 21)))
    err = np.array([s.forces_n - s.true_forces_n for s in samples])
    assert np.abs(err).mean() < 0.03 and np.abs(err).max() < 0.1  # N: noise 0.03, drift 0.02 N/s^0.5
    truth = np.array([s.true_forces_n for s in samples])
    assert truth[:, 2].max() > 2.0 and np.abs(truth[:, :2]).max() > 0.5  # real forces, not zeros
    # paired by timestamp: the frame's host time recovered through offsets, rate errors and latency
    times = [s.frame_host_s - sim.camera.exposure_host_s(s.frame) for s in samples]
    assert np.abs(times).max() < 2e-3
    assert sim.camera.renders == 20  # only the paired frames are rendered
    s = samples[0]
    assert s.image.shape == (720, 1280) and s.image.dtype == np.uint8
    assert s.labels().tolist() == [s.pose.z_mm, s.pose.alpha_deg, s.pose.beta_deg, *s.forces_n.tolist()]
    assert any(x.slipped for x in samples) and not all(x.slipped for x in samples)


def test_dwell_too_short_for_a_frame_is_a_config_error():
    rig = SimulatedRig("index").as_rig()
    with pytest.raises(ConfigError, match="dwell_s"):
        collect_sample(rig, 1, draw_pose(0, 1), TapParams(dwell_s=0.1))


# -- writing, resuming --------------------------------------------------------------------------
def test_lab_layout_readable_by_read_recording(tmp_path):
    out = tmp_path / "c"
    summary = run_collection(out, "thumb", 5, seed=3)
    assert summary["collected"] == 5
    rec = read_recording(out)
    assert len(rec) == 5 and rec.reference_image is not None
    for col in ("pose_z", "pose_Rx", "pose_Ry", "shear_x", "shear_y", "fx_n", "fy_n", "fz_n",
                "true_fx_n", "true_fy_n", "true_fz_n", "slipped"):
        assert rec.column(col).shape == (5,)
    assert load_frame(rec.images[0]).shape == (135, 240)
    assert rec.params["processed_image_params"]["size"] == [240, 135]
    params = rec.params["collect_params"]
    assert params["sensor"] == "thumb" and params["seed"] == 3 and params["filter"]["moving_average_n"] == 50
    assert params["rig"]["ft"]["rate_hz"] == 1000.0 and params["rig"]["camera"]["rate_hz"] == 60.0
    expected_z = [draw_pose(3, i).z_mm for i in range(1, 6)]
    assert rec.column("pose_z").tolist() == pytest.approx(expected_z, abs=1e-6)


@pytest.mark.slow
def test_resume_after_interruption_matches_an_uninterrupted_run(tmp_path):
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    run_collection(whole, "index", 20, seed=5)
    run_collection(cut, "index", 10, seed=5)
    # kill -9 mid-row: half of row 10 on disk, and image 11 written before its row
    text = (cut / "targets.csv").read_text()
    (cut / "targets.csv").write_text(text[: len(text) - len(text.splitlines()[-1]) // 2 - 1])
    cv2.imwrite(str(cut / "processed_images" / "image_11.png"), np.zeros((135, 240), np.uint8))
    (cut / "processed_images" / "image_12.png.tmp").write_bytes(b"partial")
    summary = run_collection(cut, "index", 20, seed=5)
    assert summary["resumed_at"] == 10 and summary["collected"] == 11
    rows = _rows(cut)
    assert [r["sensor_image"] for r in rows] == [f"image_{i}.png" for i in range(1, 21)]
    assert sorted(p.name for p in (cut / "processed_images").iterdir()) == sorted(
        ["image_0.png"] + [f"image_{i}.png" for i in range(1, 21)])
    assert rows == _rows(whole)  # same poses, and the same labels too
    a = cv2.imread(str(cut / "processed_images" / "image_11.png"), cv2.IMREAD_GRAYSCALE)
    b = cv2.imread(str(whole / "processed_images" / "image_11.png"), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(a, b)
    assert run_collection(cut, "index", 20, seed=5)["collected"] == 0  # complete: nothing to redo


def test_resume_refuses_a_folder_with_other_settings(tmp_path):
    out = tmp_path / "c"
    run_collection(out, "ring", 2, seed=1)
    with pytest.raises(ResumeMismatchError, match="seed") as info:
        run_collection(out, "ring", 4, seed=2)
    assert str(out) in str(info.value) and "new --out" in str(info.value)
    with pytest.raises(ResumeMismatchError, match="sensor"):
        run_collection(out, "little", 4, seed=1)
    with pytest.raises(ResumeMismatchError, match="ranges.z_mm"):
        run_collection(out, "ring", 4, seed=1, ranges=PoseRanges(z_mm=(0.5, 4.0)))
    assert len(_rows(out)) == 2
    stranger = tmp_path / "other"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("mine")
    with pytest.raises(CollectionError, match="not a collection folder"):
        run_collection(stranger, "ring", 2)
    assert params_diff({"n": 1, "a": {"b": 1}}, {"n": 2, "a": {"b": 2}}) == ["a.b"]


@pytest.mark.slow
def test_split_and_datasets(tmp_path):
    assert [len(s) for s in split_indices(3000, 0.2, 0)] == [2400, 600]
    train, val = split_indices(50, 0.2, 1)
    assert not set(train) & set(val) and sorted([*train, *val]) == list(range(1, 51))
    summary = build_datasets(tmp_path / "ds", ["thumb", "index"], n_train=4, n_val=1, n_test=2, workers=2,
                             show_progress=False)
    assert summary["samples_collected"] == 2 * (5 + 2)
    for finger in ("thumb", "index"):
        sizes = {s: len(read_recording(tmp_path / "ds" / finger / s)) for s in ("train", "val", "test")}
        assert sizes == {"train": 4, "val": 1, "test": 2}
        names = {p.name for s in ("train", "val")
                 for p in read_recording(tmp_path / "ds" / finger / s).images}
        assert len(names) == 5
        test_params = json.loads((tmp_path / "ds" / finger / "test" / "collect_params.json").read_text())
        assert test_params["seed"] == 1000
    assert json.loads((tmp_path / "ds" / "datasets_summary.json").read_text())["wall_s"] > 0
    again = build_datasets(tmp_path / "ds", ["thumb", "index"], n_train=4, n_val=1, n_test=2, workers=2,
                           show_progress=False)
    assert again["samples_collected"] == 0 and again["previous_runs"][0]["samples_collected"] == 14


# -- CLI ----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_farm_collect_cli_end_to_end(tmp_path):
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "control_pc.cli", "collect", "--sensor", "index", "--n", "5",
           "--out", str(out), "--seed", "7", "--no-progress"]
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert len(read_recording(out)) == 5
    refused = subprocess.run(cmd[:-2] + ["8", "--no-progress"], cwd=REPO, capture_output=True, text=True,
                             timeout=60)
    assert refused.returncode == 2 and "refusing to resume" in refused.stderr and str(out) in refused.stderr


@pytest.mark.slow
def test_farm_datasets_samples_a_narrower_working_range(tmp_path):
    out = tmp_path / "light"
    cmd = [sys.executable, "-m", "control_pc.cli", "datasets", "--out", str(out), "--sensors", "index",
           "--train", "8", "--val", "2", "--test", "2", "--workers", "1", "--no-progress",
           "--ranges", '{"z_mm": [0.1, 0.6], "x_mm": [-0.3, 0.3]}']
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    params = json.loads((out / "index" / "trainval" / "collect_params.json").read_text())
    assert params["ranges"]["z_mm"] == [0.1, 0.6] and params["ranges"]["y_mm"] == [-2.0, 2.0]
    rows = list(csv.DictReader(open(out / "index" / "trainval" / "targets.csv")))
    z = np.array([float(r["pose_z"]) for r in rows])
    x = np.array([float(r["shear_x"]) for r in rows])
    assert len(rows) == 10 and z.min() >= 0.1 and z.max() <= 0.6 and np.abs(x).max() <= 0.3


@pytest.mark.parametrize("ranges, message", [('{"depth": [0, 1]}', "unknown key"),
                                             ('{"z_mm": [1.0, 0.5]}', "low <= high"),
                                             ('{"z_mm": 1.0}', "z_mm must be [low, high]"),
                                             ("[0.1, 1]", "JSON object")])
@pytest.mark.slow
def test_farm_datasets_refuses_bad_ranges_by_name(tmp_path, ranges, message):
    cmd = [sys.executable, "-m", "control_pc.cli", "datasets", "--out", str(tmp_path / "x"),
           "--ranges", ranges]
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and message in done.stderr and "--ranges" in done.stderr
    assert not (tmp_path / "x").exists()
