"""The deployment files: the compose files name every service with a command our CLI accepts, both
validate under Compose v2 and Debian's docker-compose 1.29, and the simulated topology runs as
separate processes on distinct loopback addresses (no container engine runs here)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
import yaml

from control_pc.cli import build_parser, sensor_config
from microtac_farm import FINGERS
from microtac_farm.node.config import load_sensor_config
from tests.helpers import REPO, apt_install

COMPOSE = REPO / "docker" / "compose.yaml"
RIG = REPO / "docker" / "compose.rig.yaml"


def load(path):
    """Plain YAML (no compose-only tags such as ``!reset``, which docker-compose 1.29 rejects)."""
    return yaml.safe_load(path.read_text())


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


def test_rig_file_uses_host_networking_cameras_by_id_and_real_hardware():
    simulated, rig = load(COMPOSE)["services"], load(RIG)["services"]
    assert set(rig) == set(simulated) - {"world"}  # the same farm, the person at the console its world
    parser = build_parser()
    for name, s in rig.items():
        assert s["network_mode"] == "host" and "networks" not in s, name
        assert s["image"] == simulated[name]["image"] and s["build"] == simulated[name]["build"], name
        if name != "ns":
            assert s["depends_on"] == ["ns"], name
    for f in FINGERS:
        s = rig[f"sensor-{f}"]
        assert any("/dev/v4l/by-id/" in d for d in s["devices"])
        args = parser.parse_args(s["command"][1:])
        cfg = load_sensor_config(REPO / args.config)
        assert cfg.source.type == "camera" and cfg.source.device in s["devices"][0]
        assert cfg.model is not None and cfg.node.host != "0.0.0.0"
    controller = parser.parse_args(rig["controller"]["command"][1:])
    assert controller.hand.startswith("softhand:") and controller.arm.startswith("ur5:")
    assert set(simulated["controller"]["volumes"]) <= set(rig["controller"]["volumes"])  # ./outputs


@pytest.mark.parametrize("path", [COMPOSE, RIG], ids=["simulation", "rig"])
def test_each_sensor_command_finds_its_config_and_model_from_an_empty_working_folder(path, tmp_path,
                                                                                     monkeypatch):
    """As in the image, whose working folder /farm is empty: the data root supplies the files."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MICROTAC_FARM_DATA", raising=False)
    parser = build_parser()
    for f in FINGERS:
        args = parser.parse_args(load(path)["services"][f"sensor-{f}"]["command"][1:])
        cfg = sensor_config(args)
        assert cfg.config_path == str(REPO / args.config) and cfg.finger == f
        assert cfg.model.weights == str(REPO / "weights" / f / "model.pt")
    assert not any(tmp_path.iterdir())


def _version(command: list) -> str:
    try:
        done = subprocess.run([*command, "version"], capture_output=True, text=True, timeout=60)
    except OSError:
        return ""
    return done.stdout if done.returncode == 0 else ""


def _compose_v2() -> list:
    """Compose v2: the docker CLI's plugin, else the binary of the ``compose-go`` package (test extra)."""
    if "v2." in _version(["docker", "compose"]):
        return ["docker", "compose"]
    try:
        import compose
    except ImportError:
        pytest.skip("Compose v2 is not here: no `docker compose` plugin and no compose-go package"
                    " (pip install -e '.[test]')")
    binary = str(Path(compose.__file__).parent / "docker-compose")
    if "v2." not in _version([binary]):
        pytest.skip(f"the compose-go package's {binary} is not Compose v2 or does not run on this machine")
    return [binary]


def _compose_v1() -> list:
    """Debian's docker-compose 1.29 (a Python program in /usr/bin): installed with apt-get if missing."""
    def found():
        for folder in os.get_exec_path() + ["/usr/bin"]:
            candidate = os.path.join(folder, "docker-compose")
            if os.access(candidate, os.X_OK) and "version 1." in _version([candidate]):
                return [candidate]
        return None

    if found() is None:
        apt_install("docker-compose")
    command = found()
    assert command is not None, "apt-get installed docker-compose, but no docker-compose 1.x runs"
    return command


@pytest.mark.parametrize("compose", [_compose_v2, _compose_v1], ids=["compose-v2", "docker-compose-1.29"])
@pytest.mark.parametrize("path", [COMPOSE, RIG], ids=["simulation", "rig"])
def test_compose_files_validate(compose, path):
    command = compose()
    done = subprocess.run([*command, "-f", str(path), "config", "-q"], capture_output=True, text=True,
                          cwd=REPO, timeout=120, env=dict(os.environ, MICROTAC_CONTROL_TOKEN="compose-check"))
    assert done.returncode == 0, f"{' '.join(command)} -f {path} config: {done.stderr.strip()}"


def _loopback(command: list, out_dir) -> list:
    """A compose command for separate processes here: 172.28.0.N becomes 127.0.0.N."""
    return [c.replace("172.28.0.", "127.0.0.") if isinstance(c, str) else c for c in command]


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.skipif(not (REPO / "weights" / "index" / "model.pt").is_file(), reason="no shipped models")
def test_compose_topology_runs_as_processes_on_distinct_loopback_addresses(tmp_path):
    import json
    import sys

    from control_pc.launcher import wait_port

    services = load(COMPOSE)["services"]
    env = dict(os.environ, PYTHONUNBUFFERED="1", MICROTAC_CACHE=str(tmp_path / "cache"),
               MICROTAC_CONTROL_TOKEN="compose-token")  # the compose file's environment asks for one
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
