"""The deployment files: the compose file names every service with a command our CLI accepts, and
the same topology runs as separate processes on distinct loopback addresses (no container engine
runs here)."""

from __future__ import annotations

import shutil
import subprocess

import pytest
import yaml

from control_pc.cli import build_parser
from microtac_farm import FINGERS
from microtac_farm.config import load_sensor_config
from tests.helpers import REPO

COMPOSE = REPO / "docker" / "compose.yaml"
RIG = REPO / "docker" / "compose.rig.yaml"


class ComposeLoader(yaml.SafeLoader):
    """PyYAML with the compose spec's ``!reset`` / ``!override`` tags."""


ComposeLoader.add_constructor("!reset", lambda loader, node: None)
ComposeLoader.add_constructor("!override", lambda loader, node: loader.construct_object(node.value)
                              if isinstance(node, yaml.ScalarNode) else loader.construct_sequence(node)
                              if isinstance(node, yaml.SequenceNode) else loader.construct_mapping(node))


def load(path):
    return yaml.load(path.read_text(), Loader=ComposeLoader)


def _option(command: list, name: str):
    return command[command.index(name) + 1] if name in command else None


def test_compose_names_every_service_and_each_command_parses():
    compose = load(COMPOSE)
    services = compose["services"]
    assert set(services) == {"ns", "world", "controller", *(f"sensor-{f}" for f in FINGERS)}
    parser = build_parser()
    for name, service in services.items():
        command = service["command"]
        assert command[0] == "farm", name
        args = parser.parse_args(command[1:])  # our CLI accepts it as written
        address = service["networks"]["farm"]["ipv4_address"]
        if name.startswith("sensor-"):
            finger = name.split("-", 1)[1]
            cfg = load_sensor_config(REPO / args.config)
            assert cfg.finger == finger
            assert args.host == address  # the daemon listens on its own address: its URIs work
            assert (REPO / f"weights/{finger}/model.pt").parent.is_dir()
        if name in ("ns", "world"):
            assert args.host == address
    ns_address = services["ns"]["networks"]["farm"]["ipv4_address"]
    assert _option(services["controller"]["command"], "--farm") == f"{ns_address}:9090"
    assert services["controller"]["command"][1:3] == ["run", "exp1"]


def test_rig_override_uses_host_networking_cameras_by_id_and_real_hardware():
    rig = load(RIG)["services"]
    parser = build_parser()
    for f in FINGERS:
        s = rig[f"sensor-{f}"]
        assert s["network_mode"] == "host"
        assert any("/dev/v4l/by-id/" in d for d in s["devices"])
        args = parser.parse_args(s["command"][1:])
        cfg = load_sensor_config(REPO / args.config)
        assert cfg.source.type == "camera" and cfg.source.device in s["devices"][0]
        assert cfg.model is not None and cfg.node.host != "0.0.0.0"
    controller = parser.parse_args(rig["controller"]["command"][1:])
    assert controller.hand.startswith("softhand:") and controller.arm.startswith("ur5:")
    assert rig["world"].get("profiles") == ["simulation"]


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose is not installed here")
def test_compose_config_validates():
    for files in (["-f", str(COMPOSE)], ["-f", str(COMPOSE), "-f", str(RIG)]):
        subprocess.run(["docker-compose", *files, "config", "-q"], check=True, cwd=REPO)


def _loopback(command: list, out_dir) -> list:
    """A compose command for separate processes here: 172.28.0.N becomes 127.0.0.N."""
    return [c.replace("172.28.0.", "127.0.0.") if isinstance(c, str) else c for c in command]


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.skipif(not (REPO / "weights" / "index" / "model.pt").is_file(), reason="no shipped models")
def test_compose_topology_runs_as_processes_on_distinct_loopback_addresses(tmp_path):
    import json
    import os
    import sys

    from control_pc.launcher import wait_port

    services = load(COMPOSE)["services"]
    env = dict(os.environ, PYTHONUNBUFFERED="1", MICROTAC_CACHE=str(tmp_path / "cache"))
    procs, logs = [], []

    def start(name):
        command = _loopback(services[name]["command"], tmp_path)
        fh = open(tmp_path / f"{name}.log", "wb")  # noqa: SIM115 - closed below
        logs.append(fh)
        procs.append(subprocess.Popen([sys.executable, "-m", "control_pc.cli", *command[1:]], cwd=REPO,
                                      stdout=fh, stderr=subprocess.STDOUT, env=env))
        return command

    try:
        start("ns")
        assert wait_port("127.0.0.2", 9090, timeout_s=20, proc=procs[-1])
        start("world")
        for f in FINGERS:
            start(f"sensor-{f}")
        controller = _loopback(services["controller"]["command"], tmp_path)
        controller = controller[:controller.index("--out")] + [
            "--out", str(tmp_path / "outputs"), "--trials", "1", "--masses", "100", "--inputs", "step",
            "--no-baselines"]
        done = subprocess.run([sys.executable, "-m", "control_pc.cli", *controller[1:]], cwd=REPO, env=env,
                              capture_output=True, text=True, timeout=240)
        assert done.returncode in (0, 1), done.stdout[-2000:] + done.stderr[-2000:]
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        for fh in logs:
            fh.close()
    (folder,) = (tmp_path / "outputs" / "exp1").iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["trials"] == 1 and summary["conditions"][0]["dropped"] == 0
    config = json.loads((folder / "config.json").read_text())
    assert config["rig"] == "farm 127.0.0.2:9090"
    log = (tmp_path / "sensor-ring.log").read_text()
    assert "127.0.0.14" in log  # the node served on its own address
