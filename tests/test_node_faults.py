"""A node's own faults: a frame of the wrong size is counted and refused (or resized when the config
says so), and a node whose frame source gave up says so, unregisters and exits for its supervisor."""

from __future__ import annotations

import subprocess
import threading
import time

import numpy as np
import pytest

from microtac_farm.common.errors import FrameError, FrameSizeError
from microtac_farm.node.config import load_sensor_config
from microtac_farm.node.sensor import VirtualSensor
from microtac_farm.node.sources.base import FrameSource
from tests.helpers import write_sensor_config


class _Scripted(FrameSource):
    """Frames of the given shapes, one every 5 ms; then ``FrameError`` for ever (a camera gone)."""

    def __init__(self, shapes):
        super().__init__("scripted")
        self.shapes = list(shapes)

    def _grab(self):
        time.sleep(0.005)
        if not self.shapes:
            raise FrameError("scripted camera unplugged")
        h, w = self.shapes.pop(0)
        return np.full((h, w), 128, np.uint8), f"{w}x{h}"


def _config(tmp_path, recording, **processing):
    path = write_sensor_config(tmp_path / "index.yaml", "index", recording, 9999, 9998,
                               processing={"size": [240, 135], **processing})
    return load_sensor_config(path)


def _wait(predicate, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.01)
    return predicate()


def test_a_frame_of_another_size_is_counted_and_refused(tmp_path, recording):
    shapes = [(360, 640)] * 3 + [(720, 1280)] * 2 + [(360, 640)] * 200
    with VirtualSensor(_config(tmp_path, recording), source=_Scripted(shapes)) as sensor:
        assert _wait(lambda: sensor.frames_refused == 2, 5)
        assert sensor.read_next(5, timeout_s=5) is not None
        info = sensor.info()
        assert info["frames_refused"] == 2 and info["frames_resized"] == 0
        assert "1280x720" in sensor.pipeline_error and "640x360" in sensor.pipeline_error
    with pytest.raises(FrameSizeError, match="frames are 320x180"):
        v = VirtualSensor(_config(tmp_path, recording, input_size=[320, 180]), source=_Scripted([]))
        v.process(np.zeros((360, 640), np.uint8))


def test_a_frame_of_another_size_is_resized_when_the_config_says_so(tmp_path, recording):
    shapes = [(360, 640)] * 2 + [(720, 1280)] * 3 + [(360, 640)] * 200
    cfg = _config(tmp_path, recording, resize_other_sizes=True)
    with VirtualSensor(cfg, source=_Scripted(shapes)) as sensor:
        assert sensor.read_next(5, timeout_s=5) is not None
        assert sensor.frames_resized == 3 and sensor.frames_refused == 0


def test_a_source_that_gave_up_is_reported_in_every_reading(tmp_path, recording):
    with VirtualSensor(_config(tmp_path, recording), source=_Scripted([(360, 640)] * 5)) as sensor:
        assert _wait(lambda: sensor.source_failed is not None, 10)
        assert "unplugged" in sensor.source_failed and "giving up" in sensor.source_failed
        assert sensor.read()["problem"].startswith("frame source gave up")
        assert sensor.info()["source_failed"] == sensor.source_failed


@pytest.mark.slow
def test_a_node_whose_source_gave_up_unregisters_and_exits_for_its_supervisor(tmp_path, recording):
    """A replay of a folder whose frames all fail to decode: 25 bad frames in a row and the source
    gives up; the node process unregisters and exits with code 3."""
    import Pyro5.errors

    from control_pc.launcher import LocalFarm, free_port
    from microtac_farm.node.daemon import name_server_proxy

    broken = tmp_path / "broken"
    (broken / "processed_images").mkdir(parents=True)
    for i in range(40):
        (broken / "processed_images" / f"image_{i}.png").write_bytes(b"not a png")
    (broken / "targets.csv").write_text("sensor_image,time_s\n" + "".join(
        f"image_{i}.png,{i / 60:.4f}\n" for i in range(40)))
    ns_port, port = free_port(), free_port()
    cfg = write_sensor_config(tmp_path / "ring.yaml", "ring", broken, port, ns_port, reference=None)
    with LocalFarm(ns_port=ns_port, log_dir=tmp_path / "logs") as local:
        local.start_name_server()
        seen = threading.Event()

        def watch():
            while not seen.is_set():
                try:
                    with name_server_proxy("127.0.0.1", ns_port) as ns:
                        if ns.list(prefix="microtac.sensor.ring"):
                            seen.set()
                except Pyro5.errors.CommunicationError:
                    pass
                time.sleep(0.02)

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        proc = local.start_node(str(cfg), port=port, finger="ring", wait=False)
        try:
            assert proc.wait(60) == 3
        except subprocess.TimeoutExpired:
            pytest.fail("the node kept running with a source that gave up")
        seen.set()
        with name_server_proxy("127.0.0.1", ns_port) as ns:
            assert ns.list(prefix="microtac.sensor.ring") == {}
    text = (tmp_path / "logs" / "sensor-ring.log").read_text()
    assert "gave up" in text and "exiting with code 3" in text
