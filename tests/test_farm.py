"""A real Pyro5 name server and five real sensor-node processes on 127.0.0.1, and the farm client."""

from __future__ import annotations

import signal
import subprocess
import time

import Pyro5.api
import pytest

from control_pc.farm.client import SensorFarm, discover
from control_pc.launcher import LocalFarm, free_port, wait_port
from microtac_farm import FINGERS
from microtac_farm.common.errors import NoPredictionsError, StaleReadingError
from microtac_farm.node.sensor import image_from_payload
from tests.helpers import PYTHON, REPO, write_sensor_config
from tests.helpers import wait_until as _wait

pytestmark = pytest.mark.slow  # every test here starts a name server, nodes or a `farm` command as processes

REPLAY_HZ = 60.0




@pytest.fixture(scope="module")
def five_nodes(tmp_path_factory, recording):
    tmp = tmp_path_factory.mktemp("farm")
    ns_port = free_port()
    local = LocalFarm(ns_port=ns_port, log_dir=tmp / "logs")
    local.start_name_server()
    for finger in FINGERS:
        port = free_port()
        cfg = write_sensor_config(tmp / f"{finger}.yaml", finger, recording, port, ns_port)
        local.start_node(str(cfg), port=port, finger=finger, wait=False)
    farm = SensorFarm("127.0.0.1", ns_port, stale_after_s=0.1, discovery_period_s=0.2).start()
    try:
        assert farm.wait_for(FINGERS, timeout_s=30), [s.reason for s in farm.status()]
        yield local, farm
    finally:
        farm.close()
        local.close()


def test_all_five_nodes_are_discovered_by_metadata(five_nodes):
    local, farm = five_nodes
    found = discover("127.0.0.1", local.ns_port)
    assert sorted(found) == sorted(FINGERS)
    assert all(uri.startswith(f"PYRO:microtac.sensor.{f}@127.0.0.1:") for f, uri in found.items())
    assert farm.fingers == list(FINGERS)  # thumb to little


def test_readings_arrive_from_each_node_at_the_replay_rate(five_nodes):
    _local, farm = five_nodes
    first = {f: farm.latest(f, max_age_s=1.0).frame_index for f in FINGERS}
    t0 = time.monotonic()
    time.sleep(2.0)
    elapsed = time.monotonic() - t0
    for finger in FINGERS:
        reading = farm.latest(finger, max_age_s=1.0)
        frames_per_s = (reading.frame_index - first[finger]) / elapsed
        status = farm.cache.status(finger)
        assert 0.8 * REPLAY_HZ < frames_per_s < 1.2 * REPLAY_HZ, finger
        assert 0.8 * REPLAY_HZ < status.rate_hz < 1.2 * REPLAY_HZ, finger
        assert reading.ssim is not None and 0 < reading.ssim <= 1
        # a node without a model says so; nothing reads that as zero force
        assert not reading.has_predictions
        with pytest.raises(NoPredictionsError, match="not zero force"):
            _ = reading.forces_n


def test_images_cross_only_on_request_as_bytes(five_nodes):
    local, _farm = five_nodes
    uri = discover("127.0.0.1", local.ns_port)["middle"]
    with Pyro5.api.Proxy(uri) as proxy:
        proxy._pyroSerializer = "msgpack"
        payload = proxy.image("processed")
        assert isinstance(payload["data"], bytes)
        assert image_from_payload(payload).shape == (135, 240)
        with pytest.raises(ValueError, match="stage"):  # the node's error, re-raised typed here
            proxy.image("thermal")
    with Pyro5.api.Proxy(uri) as proxy:  # serpent base64-encodes bytes; the decoder handles it
        proxy._pyroSerializer = "serpent"
        assert image_from_payload(proxy.image("raw")).shape == (180, 320, 3)


def test_sigkilled_node_is_stale_within_200ms_and_never_served_fresh(five_nodes):
    local, farm = five_nodes
    before = farm.latest("thumb", max_age_s=0.5)
    local.kill_node("thumb", signal.SIGKILL)
    t_kill = time.monotonic()
    assert _wait(lambda: farm.cache.status("thumb").stale, timeout_s=0.2), "not stale within 200 ms"
    assert time.monotonic() - t_kill <= 0.25
    status = farm.cache.status("thumb")
    assert status.reading is not None and status.reading.frame_index >= before.frame_index
    with pytest.raises(StaleReadingError, match="thumb"):
        farm.latest("thumb", max_age_s=60.0)  # however lax the caller, a dead node's reading is not fresh
    time.sleep(0.05)
    assert farm.cache.status("thumb").age_ms > status.age_ms  # its age keeps growing
    for finger in ("index", "middle", "ring", "little"):  # the others carry on
        assert not farm.cache.status(finger).stale


def test_restarted_node_is_picked_up_without_restarting_the_client(five_nodes):
    local, farm = five_nodes
    if local.nodes["thumb"].poll() is None:
        local.kill_node("thumb", signal.SIGKILL)
    local.restart_node("thumb")
    assert farm.wait_for(["thumb"], timeout_s=10)
    status = farm.cache.status("thumb")
    assert status.reconnects >= 1 and status.connected and not status.stale


def test_status_command_prints_every_finger(five_nodes):
    local, _farm = five_nodes
    out = subprocess.run([PYTHON, "-m", "control_pc.cli", "status", "--ns", f"127.0.0.1:{local.ns_port}",
                          "--wait", "1.0"], capture_output=True, text=True, timeout=30, cwd=REPO)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    for finger in FINGERS:
        row = next(line for line in lines if line.startswith(finger))
        assert "127.0.0.1:" in row and "no model: no forces" in row and " ok" in row
        rate = float(row.split()[2])
        assert rate > 0.5 * REPLAY_HZ


def test_node_started_before_the_name_server_registers_when_it_comes_up(tmp_path, recording):
    ns_port, port = free_port(), free_port()
    cfg = write_sensor_config(tmp_path / "ring.yaml", "ring", recording, port, ns_port)
    with LocalFarm(ns_port=ns_port, log_dir=tmp_path / "logs") as local:
        local.start_node(str(cfg), port=port, finger="ring")
        time.sleep(0.5)  # the node is up and retrying; no name server yet
        local.start_name_server()
        assert _wait(lambda: "ring" in _safe_discover(ns_port), timeout_s=10, step_s=0.1)
        with SensorFarm("127.0.0.1", ns_port) as farm:
            assert farm.wait_for(["ring"], timeout_s=10)
        # a name-server restart loses every registration; the node registers again by itself
        local.stop_name_server()
        local.start_name_server()
        assert _wait(lambda: "ring" in _safe_discover(ns_port), timeout_s=10, step_s=0.1)
        # and it unregisters on a clean shutdown
        local.kill_node("ring", signal.SIGTERM)
        assert "ring" not in _safe_discover(ns_port)
    log = (tmp_path / "logs" / "sensor-ring.log").read_text()
    assert "unreachable" in log and "registered microtac.sensor.ring" in log


def _safe_discover(ns_port: int) -> dict:
    try:
        return discover("127.0.0.1", ns_port)
    except Exception:  # the name server is still starting
        return {}


def _run_sensor(config, *extra, timeout=30):
    return subprocess.run([PYTHON, "-m", "control_pc.cli", "sensor", "--config", str(config), *extra],
                          capture_output=True, text=True, timeout=timeout, cwd=REPO)


def test_malformed_config_gives_a_clear_error(tmp_path):
    bad = tmp_path / "index.yaml"
    bad.write_text("finger: index\nsource:\n  type: replay\n  path: [oops\n")
    out = _run_sensor(bad)
    assert out.returncode == 2
    assert str(bad) in out.stderr and "malformed YAML at line" in out.stderr
    assert "Traceback" not in out.stderr


def test_missing_weights_fail_at_start_naming_the_file(tmp_path, recording):
    cfg = write_sensor_config(tmp_path / "little.yaml", "little", recording, free_port(), free_port(),
                              model={"weights": str(tmp_path / "missing.pt")})
    out = _run_sensor(cfg)
    assert out.returncode == 2 and "missing.pt" in out.stderr and "Traceback" not in out.stderr


def test_corrupt_frame_is_reported_by_name_and_the_node_carries_on(tmp_path):
    from microtac_farm.common.recordings import write_recording
    from tests.helpers import synthetic_frames

    rec = tmp_path / "rec"
    write_recording(rec, synthetic_frames(6))
    images = rec / "processed_images"
    (images / "image_0.png").write_bytes((images / "image_1.png").read_bytes())
    (rec / "processed_images" / "image_3.png").write_bytes(b"garbage")
    ns_port, port = free_port(), free_port()
    cfg = write_sensor_config(tmp_path / "index.yaml", "index", rec, port, ns_port,
                              source={"rate_hz": 30.0})
    with LocalFarm(ns_port=ns_port, log_dir=tmp_path / "logs") as local:
        local.start_name_server()
        local.start_node(str(cfg), port=port, finger="index")
        with SensorFarm("127.0.0.1", ns_port) as farm:
            assert farm.wait_for(["index"], timeout_s=10)
            time.sleep(0.5)  # past the corrupt frame at least once
            assert not farm.cache.status("index").stale
            with Pyro5.api.Proxy(f"PYRO:microtac.sensor.index@127.0.0.1:{port}") as proxy:
                info = proxy.info()
    assert info["source"]["frame_errors"] >= 1 and "image_3.png" in info["source"]["last_error"]
    log = (tmp_path / "logs" / "sensor-index.log").read_text()
    assert "corrupt frame" in log and "image_3.png" in log


def test_port_in_use_is_a_clear_error(tmp_path, recording):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        cfg = write_sensor_config(tmp_path / "ring.yaml", "ring", recording, port, free_port())
        out = _run_sensor(cfg)
    assert out.returncode == 2 and f"127.0.0.1:{port}" in out.stderr and "another node" in out.stderr


def test_wait_port_gives_up_on_a_dead_process():
    proc = subprocess.Popen([PYTHON, "-c", "pass"])
    proc.wait()
    assert not wait_port("127.0.0.1", free_port(), timeout_s=1, proc=proc)
