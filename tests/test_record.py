"""``--record``: every frame a real node processed reaches the run folder, losslessly, and every
hand and arm command is logged as it is sent."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import time

import cv2
import numpy as np
import pytest

from control_pc.launcher import LocalFarm, free_port, wait_port
from control_pc.replay.record import CommandLog, FrameRecorder, RecordingArm, RecordingHand
from control_pc.replay.replay import ReplayArm, ReplayHand
from microtac_farm.common.recordings import load_frame, read_recording
from microtac_farm.node.config import load_sensor_config
from microtac_farm.node.processing import process_frame
from tests.helpers import write_sensor_config


@contextlib.contextmanager
def thumb_node(tmp_path, recording):
    """A name server and the thumb's node replaying ``recording``: yields (config path, URI)."""
    ns_port, port = free_port(), free_port()
    cfg = write_sensor_config(tmp_path / "thumb.yaml", "thumb", recording, port, ns_port)
    local = LocalFarm(ns_port=ns_port, log_dir=tmp_path / "logs")
    local.start_name_server()
    try:
        local.start_node(str(cfg), port=port, finger="thumb", wait=False)
        assert wait_port("127.0.0.1", port, timeout_s=60, proc=local.nodes["thumb"])
        yield cfg, f"PYRO:microtac.sensor.thumb@127.0.0.1:{port}"
    finally:
        local.close()


@pytest.mark.slow
def test_the_recorder_keeps_every_processed_frame_losslessly(tmp_path, recording):
    with thumb_node(tmp_path, recording) as (cfg, uri):
        recorder = FrameRecorder(tmp_path / "record", {"thumb": uri}, poll_s=0.1).start()
        deadline = time.monotonic() + 30
        while recorder.written()["thumb"] < 90 and time.monotonic() < deadline:
            time.sleep(0.1)
        kept = recorder.close()["thumb"]
    assert kept["missed"] == 0 and kept["frames"] >= 90
    rec = read_recording(tmp_path / "record" / "frames" / "thumb")
    assert len(rec) == kept["frames"]
    with open(tmp_path / "record" / "frames" / "thumb" / "targets.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    times = np.array([float(r["time_s"]) for r in rows])
    assert np.all(np.diff(times) > 0)  # capture times, in order
    # the replayed recording loops over its 120 frames: node frame k is recording frame k mod 120
    source = read_recording(recording)
    processing = load_sensor_config(cfg).processing
    for r in rows[:: max(1, len(rows) // 10)]:
        k = int(r["frame_index"])
        expected = process_frame(load_frame(source.images[k % len(source)]), processing)
        stored = cv2.imread(str(rec.root / "processed_images" / r["sensor_image"]), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(stored, expected), r["sensor_image"]


def test_every_hand_and_arm_command_is_logged_as_sent(tmp_path):
    log = CommandLog(tmp_path / "commands.jsonl", clock=iter([1.0, 2.0, 3.0, 4.0]).__next__)
    hand = RecordingHand(ReplayHand((0, 19000)), log)
    arm = RecordingArm(ReplayArm(), log)
    hand.activate()
    assert hand.set_position(25000.7) == 19000  # clamped by the hand, logged as sent
    arm.speed_l([0.01, 0, 0, 0, 0, 0])
    arm.stop()
    log.close()
    lines = [json.loads(line) for line in (tmp_path / "commands.jsonl").read_text().splitlines()]
    assert [(c["time_s"], c["device"], c["call"]) for c in lines] == [
        (1.0, "hand", "activate"), (2.0, "hand", "set_position"), (3.0, "arm", "speed_l"),
        (4.0, "arm", "stop")]
    assert lines[1]["args"] == {"position_ticks": 25000.7} and lines[1]["sent"] == 19000
    assert lines[2]["args"]["velocity"] == [0.01, 0, 0, 0, 0, 0]


@pytest.mark.slow
def test_a_runs_recording_fetches_frames_in_a_process_of_its_own(tmp_path, recording):
    from control_pc.replay.record import RunRecording

    with thumb_node(tmp_path, recording) as (_cfg, uri):
        run = RunRecording(tmp_path / "run", clock=time.monotonic)
        run.start_frames({"thumb": uri})
        recorder = run._recorder
        assert recorder.pid != os.getpid() and recorder.poll() is None
        targets = tmp_path / "run" / "record" / "frames" / "thumb" / "targets.csv"
        deadline = time.monotonic() + 30
        def rows() -> int:
            return len(targets.read_text().splitlines()) - 1 if targets.exists() else 0

        while rows() < 60 and time.monotonic() < deadline:
            time.sleep(0.2)
        kept = run.close()
    assert recorder.poll() == 0  # stopped on close, after writing its account
    assert kept["frames"]["thumb"]["frames"] >= 60 and kept["frames"]["thumb"]["missed"] == 0
    assert json.loads((tmp_path / "run" / "record" / "recorded.json").read_text())["frames"] == kept["frames"]
    nodes = json.loads((tmp_path / "run" / "record" / "nodes.json").read_text())
    assert nodes["thumb"]["processing"]["size"] == [240, 135]
