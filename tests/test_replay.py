"""Mock hardware backed by recorded tactile frames: a recorded exp1 trial replayed through five real
node processes with the shipped models, and real TacTip frames served by a node with the shipped
real model, checked against ``farm eval`` on the same frames."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import tarfile
import time

import numpy as np
import Pyro5.api
import pytest

from control_pc.launcher import LocalFarm, free_port, wait_port
from control_pc.replay.replay import RunReplay, replay_run
from microtac_farm.learning.datasets import load_dataset
from microtac_farm.node.model.predictor import TorchPredictor
from tests.helpers import REPO, TACTIP_REAL, write_sensor_config

pytestmark = pytest.mark.slow

RECORDED = REPO / "tests" / "data" / "recorded_exp1_step.tar.xz"


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("recorded")
    with tarfile.open(RECORDED) as tar:
        tar.extractall(out, filter="data")
    (run,) = out.iterdir()
    return run


def test_the_recorded_trial_is_a_whole_exp1_step(recorded_run):
    run = RunReplay(recorded_run)
    assert run.trials() == ["step-100g-1"]
    controllers = {r["controller"] for r in run.ticks.rows}
    assert {"gentle", "force_feedback"} <= controllers
    for finger, recording in run.frames.items():
        assert len(recording) > 300, finger  # every frame the node processed, pregrasp to the end
    commands = [json.loads(line) for line in (recorded_run / "record" / "commands.jsonl").open()]
    assert {c["call"] for c in commands if c["device"] == "hand"} >= {"activate", "set_position"}


def test_replayed_through_five_real_nodes_the_controllers_send_the_recorded_commands(recorded_run, tmp_path):
    ok, (result,) = replay_run(str(recorded_run), out=str(tmp_path / "replay"))
    assert ok
    assert result.compared >= 250  # the gentle grasp and the force feedback, tick by tick
    assert result.max_hand_diff_ticks <= 1.0
    assert result.from_pipeline > 4 * result.from_predict  # mostly the nodes' own pipelines
    report = json.loads((tmp_path / "replay" / "replay.json").read_text())
    assert report["passed"] and report["trials"][0]["compared"] == result.compared


def test_a_changed_controller_fails_the_replay(recorded_run, tmp_path):
    changed = tmp_path / "changed"
    import shutil

    shutil.copytree(recorded_run, changed)
    config = json.loads((changed / "config.json").read_text())
    config["gains"]["force_feedback"]["pid"]["kp"] *= 1.5
    (changed / "config.json").write_text(json.dumps(config))
    ok, (result,) = replay_run(str(changed), out=str(tmp_path / "replay"))
    assert not ok and result.max_hand_diff_ticks > 1.0


# ---- real TacTip frames through a node ----------------------------------------------------------
CR_VAL = TACTIP_REAL / "cr_tactip" / "val"
CR_REFERENCE = TACTIP_REAL / "cr_tactip" / "train" / "processed_images" / "image_0.png"  # no contact
N_FRAMES = 90


def _lab_subset(folder, rows: list, header: list):
    """A lab-layout folder of ``rows`` of the validation set (links to the shared images)."""
    (folder / "processed_images").mkdir(parents=True)
    with open(folder / "targets.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, header)
        writer.writeheader()
        writer.writerows(rows)
    for r in rows:
        name = r["sensor_image"]
        (folder / "processed_images" / name).symlink_to(CR_VAL / "processed_images" / name)
    return folder


def _number(name: str) -> int:
    return int(name.split("_")[1].split(".")[0])


@pytest.mark.skipif(not CR_VAL.is_dir(), reason=f"real TacTip data not at {TACTIP_REAL}")
def test_a_node_serving_real_tactip_frames_predicts_what_farm_eval_scores(tmp_path, recording):
    with open(CR_VAL / "targets.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        rows = [r for _, r in zip(range(N_FRAMES), reader)]
        header = reader.fieldnames
    # with no time_s column a replay serves its frames in the order of their numbers
    rows.sort(key=lambda r: _number(r["sensor_image"]))
    subset = _lab_subset(tmp_path / "cr_val", rows, header)
    weights = REPO / "weights" / "tactip_real" / "cr_tactip" / "model.pt"
    processing = TorchPredictor(weights).metadata.processing()

    ns_port, port = free_port(), free_port()
    local = LocalFarm(ns_port=ns_port, log_dir=tmp_path / "logs")
    local.start_name_server()
    cfg = write_sensor_config(
        tmp_path / "cr.yaml", "index", recording, port, ns_port, reference=str(CR_REFERENCE),
        source={"type": "replay", "path": str(subset), "rate_hz": 20.0, "loop": False, "preload": True},
        processing={"gray": True, "bbox": None, "size": list(processing.size),
                    "interpolation": processing.interpolation},
        model={"weights": str(weights), "runtime": "onnx"})
    got: dict = {}
    try:
        local.start_node(str(cfg), port=port, finger="index", wait=False)
        assert wait_port("127.0.0.1", port, timeout_s=60, proc=local.nodes["index"])
        with Pyro5.api.Proxy(f"PYRO:microtac.sensor.index@127.0.0.1:{port}") as node:
            node._pyroTimeout = 5.0
            deadline = time.monotonic() + 60
            while max(got, default=-1) < N_FRAMES - 1 and time.monotonic() < deadline:
                for r in node.readings(max(got, default=-1), 120):
                    got[r["frame_index"]] = r["predictions"]
                time.sleep(0.3)
    finally:
        local.close()
    # a loaded node's pipeline takes the newest frame and may skip one: score what it served
    assert len(got) >= N_FRAMES // 2
    served = [rows[i] for i in sorted(got)]
    scored = _lab_subset(tmp_path / "served", served, header)
    done = subprocess.run([sys.executable, "-m", "control_pc.cli", "eval", "--weights", str(weights),
                           "--data", str(scored), "--reference", str(CR_REFERENCE),
                           "--out", str(tmp_path / "eval")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    (summary,) = (tmp_path / "eval").glob("eval/*/summary.json")
    report = json.loads(summary.read_text())
    assert report["n"] == len(got)

    ds = load_dataset(scored, "tactip_real", processing)
    keys = list(report["mae"])
    node_pred = np.array([[got[i][k] for k in keys] for i in sorted(got)])
    targets = ds.targets[[ds.names.index(r["sensor_image"]) for r in served]]
    node_mae = np.abs(node_pred - targets).mean(axis=0)
    for key, value in zip(keys, node_mae):
        assert value == pytest.approx(report["mae"][key], rel=1e-3, abs=1e-4), key
