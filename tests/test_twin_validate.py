"""Checks of the twin against real frames, and the twin's committed recordings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from microtac_farm import FINGERS
from microtac_farm.common.recordings import load_frame, read_recording
from microtac_farm.sim.twin import validate as v
from microtac_farm.sim.twin.geometry import make_sensor_params
from microtac_farm.sim.twin.sensor import TwinSensor
from tests.helpers import REPO, needs_real_data
from tests.helpers import TACTIP_REAL as REAL

RECORDINGS = REPO / "recordings"
needs_real = needs_real_data()


# -- markers ------------------------------------------------------------------------------------
@pytest.mark.parametrize("finger", ["index", "little"])
def test_blob_detector_finds_the_217_markers_on_the_twins_reference(finger):
    sensor = TwinSensor(make_sensor_params(finger))
    ref = sensor.reference_frame()
    assert not v.is_binary(ref)
    assert abs(len(v.detect_markers(ref)) - 217) <= 5
    noisy = sensor.reference_frame(add_noise=True)
    assert abs(len(v.detect_markers(noisy)) - 217) <= 5
    thresholded = v.lab_threshold(noisy, sensor)  # binary, as the lab's frames
    assert v.is_binary(thresholded) and thresholded.shape == (420, 420)
    assert abs(len(v.detect_markers(thresholded)) - 217) <= 5


@needs_real
def test_blob_detector_on_the_real_binary_frames():
    ref, note, stand_in = v.real_reference(REAL / "cr_tactip" / "train")
    assert v.is_binary(ref) and stand_in is None and "image_0" in note
    assert 300 <= len(v.detect_markers(ref)) <= 345  # cr_tactip's own count (327 measured)
    image, note, stand_in = v.real_reference(REAL / "franka_tactip_1" / "train")
    assert stand_in is not None and "stand-in" in note and "lowest-z" in note
    assert 280 <= len(v.detect_markers(image)) <= 340


# -- matching -------------------------------------------------------------------------------------
def _grid(n=15, pitch=20.0):
    xs, ys = np.meshgrid(np.arange(n) * pitch, np.arange(n) * pitch * np.sqrt(3) / 2)
    xs = xs + (np.arange(n)[:, None] % 2) * pitch / 2
    return np.stack([xs.ravel(), ys.ravel()], axis=1) + 50.0


def test_nearest_neighbour_matching_aliases_past_half_a_spacing_and_propagation_does_not():
    ref = _grid()
    spacing = v.marker_spacing(ref)
    assert spacing == pytest.approx(20.0)
    centre = ref.mean(axis=0)
    r = np.linalg.norm(ref - centre, axis=1)
    # a smooth shear field: the rim held, the centre moved by 0.7 spacings
    shift = np.array([1.0, 0.0]) * 0.7 * spacing * np.clip(1 - r / r.max(), 0, 1)[:, None] ** 0.5
    moved = ref + shift
    prop = v.match_propagated(ref, moved, spacing)
    ok = ~np.isnan(prop[:, 0])
    assert ok.mean() > 0.95
    assert np.abs(prop[ok] - shift[ok]).max() < 1e-6
    small = v.match_nearest(ref, ref + shift * 0.3, 0.5 * spacing)
    assert np.allclose(small, shift * 0.3)
    nn = v.displacement_summary(v.match_nearest(ref, moved, 0.5 * spacing))
    assert nn["net_px"] < v.displacement_summary(shift)["net_px"]  # what plain NN loses


def test_relations_on_synthetic_curves():
    z = np.linspace(0, 4, 50)
    rel = v.ssim_depth_relation(z, 1 - 0.1 * z)
    assert rel["spearman"] == pytest.approx(-1.0) and rel["monotonic_falling"]
    shear = np.linspace(0, 4, 81)
    disp = 5 * np.minimum(shear, 2.0)
    sat = v.shear_displacement_relation(shear, disp)
    assert sat["saturation"] == pytest.approx(1.0, abs=0.05)
    assert sat["small_px"] < sat["large_px"] == pytest.approx(10.0)
    lin = v.shear_displacement_relation(shear, 5 * shear)
    assert lin["saturation"] == pytest.approx(0.0, abs=0.05)


# -- SSIM against depth ---------------------------------------------------------------------------------
def test_ssim_falls_monotonically_with_depth_on_the_twin():
    for a in v.analyse_twin_depth_sweep("ring", np.linspace(0, 4, 9)):  # grey, lab-thresholded
        rel = v.ssim_depth_relation(a.labels["pose_z"], a.stats["ssim"])
        assert rel["spearman"] < -0.9
        assert np.all(np.diff(a.stats["ssim"]) < 0)
        # deep presses crowd the markers at the patch edge and the detector merges a few, as it
        # loses up to 6% on the real TacTips (306-329 of 327): at least 95% must be found
        assert a.stats["markers"][0] == 217 and np.all(a.stats["markers"] >= 0.95 * 217)


@needs_real
def test_ssim_falls_with_depth_on_real_cr_tactip_frames():
    a = v.analyse_real(REAL / "cr_tactip" / "train", n=80, seed=1)
    rel = v.ssim_depth_relation(a.labels["pose_z"], a.stats["ssim"])
    assert rel["spearman"] < -0.6  # measured -0.89 on 300 frames
    assert np.median(a.stats["markers"]) > 300


# -- displacement against shear -----------------------------------------------------------------------
def test_displacement_grows_with_shear_and_saturates_past_slip_on_the_twin():
    a = v.analyse_twin_shear_sweep("index", z_mm=1.5, past_slip=2.0, steps=17)
    s = v.summarise_shear_sweep(a)
    onset = s["slip_onset_mm"]
    assert 1.5 < onset < 4.0
    assert s["first_slipping_shear_mm"] > onset  # the contact model agrees with the formula
    assert s["spearman_before_slip"] > 0.95 and s["slope_before_slip_px_per_mm"] > 3
    assert s["saturation"] > 0.9 and s["saturation_truth"] > 0.9
    assert s["large_px"] == pytest.approx(s["at_onset_px"], rel=0.05)
    # detected + propagated matching follows the model's own marker motion; the detected mean
    # leaves out the few markers merged in the crowded leading edge, so it is compared in relative terms
    assert s["max_error_vs_truth_px"] < 0.15 * max(s["truth_net_px"])
    assert s["saturation_nn"] > 0.9 and max(s["net_nn_px"]) < max(s["net_px"])  # plain NN loses track


# -- the committed recordings -----------------------------------------------------------------------
@pytest.mark.parametrize("finger", FINGERS)
def test_committed_recordings_exist_and_read(finger):
    rec = read_recording(RECORDINGS / finger)
    assert len(rec) == 120 and rec.times_s is not None
    assert np.allclose(np.diff(rec.times_s), 1 / 60, atol=1e-5)
    assert rec.reference_image is not None
    ref = load_frame(rec.reference_image)
    assert ref.shape == (135, 240) and ref.dtype == np.uint8
    for k in ("pose_z", "pose_Rx", "pose_Ry", "shear_x", "shear_y", "fx_n", "fy_n", "fz_n"):
        rec.column(k)
    assert rec.column("pose_z")[0] == 0 and rec.column("pose_z").max() > 1.5
    assert rec.column("fz_n").max() > 3 and np.abs(rec.column("shear_x")).max() > 1
    meta = json.loads((RECORDINGS / finger / "recording.json").read_text())
    assert meta["finger"] == finger and meta["sensor_seed"] == 0
    assert meta["script"]["script"] == "tap_shear_line" and meta["stored_size"] == [240, 135]


def test_total_size_of_the_recordings_stays_small():
    from microtac_farm.sim.twin.recordings import folder_size_bytes

    assert folder_size_bytes(RECORDINGS) < 8.5e6


@pytest.mark.slow
def test_twin_record_regenerates_a_recording_identically(tmp_path):
    import cv2

    from control_pc.cli import main

    assert main(["twin-record", "--out", str(tmp_path), "--fingers", "middle"]) == 0
    mine, committed = tmp_path / "middle", RECORDINGS / "middle"
    files = sorted(p.relative_to(committed) for p in committed.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(mine) for p in mine.rglob("*") if p.is_file())
    for rel in files:
        if rel.suffix == ".png":  # the pixels, not the bytes: PNG encoders differ across OpenCV/zlib builds
            a, b = (cv2.imread(str(root / rel), cv2.IMREAD_UNCHANGED) for root in (mine, committed))
            assert a is not None and b is not None and a.dtype == b.dtype and np.array_equal(a, b), rel
        else:
            assert (mine / rel).read_bytes() == (committed / rel).read_bytes(), rel


@pytest.mark.slow
def test_twin_check_command_writes_its_run_folder(tmp_path):
    from control_pc.cli import main

    real = REAL if REAL.is_dir() else tmp_path / "no_real_data"
    assert main(["twin-check", "--n", "12", "--fingers", "index", "--out", str(tmp_path / "out"),
                 "--real", str(real), "--no-progress", "--docs", str(tmp_path / "docs")]) == 0
    (folder,) = (tmp_path / "out" / "twin_check").iterdir()
    for name in ("real_vs_twin.png", "checks.png", "table.md", "table.csv", "summary.json", "log.txt"):
        assert (folder / name).stat().st_size > 0, name
    summary = json.loads((folder / "summary.json").read_text())  # strict JSON: no NaN
    names = [s["sensor"] for s in summary["sensors"]]
    assert "twin index" in names and "twin index (lab threshold)" in names
    assert ("cr_tactip" in names) == REAL.is_dir()
    assert summary["shear_sweeps"][0]["slip_onset_mm"] > 0
    assert sorted(p.name for p in (tmp_path / "docs").iterdir()) == ["checks.png", "real_vs_twin.png",
                                                                     "table.md"]
