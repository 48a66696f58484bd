"""A sensor node runs on the node install: no torch, scipy or matplotlib is ever imported by a real
node process with the shipped model, replaying its recording or rendering the live twin.

The node processes run with a ``sitecustomize`` first on their path that refuses those packages and
writes down who asked, so an import tried and caught would show as well as one that succeeded.
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import Pyro5.api
import pytest

from control_pc.launcher import LocalFarm, free_port
from tests.helpers import PYTHON, REPO

pytestmark = pytest.mark.slow  # starts a name server, nodes and a world as processes

REFUSED = ("torch", "scipy", "matplotlib", "onnx")  # onnx (the exporter), not onnxruntime

BLOCKER = '''
import os, sys, traceback

_REFUSED = {refused!r}
_LOG = os.environ["MICROTAC_REFUSED_IMPORTS_LOG"]


class _Refuse:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in _REFUSED:
            with open(_LOG, "a") as fh:
                fh.write(f"{{os.getpid()}} imported {{name}}:\\n" + "".join(traceback.format_stack()))
            raise ImportError(f"{{name}} is not part of a node install")
        return None


sys.meta_path.insert(0, _Refuse())
'''


@pytest.fixture()
def node_install_env(tmp_path, monkeypatch):
    """Processes started after this fixture refuse the packages a node install has not got."""
    blocker = tmp_path / "node-install"
    blocker.mkdir()
    (blocker / "sitecustomize.py").write_text(BLOCKER.format(refused=REFUSED))
    log = tmp_path / "refused-imports.log"
    path = os.pathsep.join([str(blocker), str(REPO), os.environ.get("PYTHONPATH", "")])
    return {"PYTHONPATH": path.rstrip(os.pathsep), "MICROTAC_REFUSED_IMPORTS_LOG": str(log)}, log


def _first_reading(port: int, finger: str, timeout_s: float = 60.0) -> dict:
    uri = f"PYRO:microtac.sensor.{finger}@127.0.0.1:{port}"
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        try:
            with Pyro5.api.Proxy(uri) as proxy:
                proxy._pyroTimeout = 5.0
                reading = proxy.read_next(-1, 2.0)
                if reading is not None:
                    return reading
        except Exception as exc:  # noqa: BLE001 - the node is still starting
            last = exc
        time.sleep(0.1)
    raise AssertionError(f"no reading from {uri} within {timeout_s} s ({last})")


def test_the_blocker_refuses_torch(node_install_env):
    env, log = node_install_env
    done = subprocess.run([PYTHON, "-c", "import torch"], env={**os.environ, **env},
                          capture_output=True, text=True, timeout=60)
    assert done.returncode != 0 and "not part of a node install" in done.stderr
    assert "imported torch" in log.read_text()


@pytest.mark.parametrize("config", ["configs/sensors/index.yaml", "configs/sensors/live/index.yaml"])
def test_a_node_with_the_shipped_model_never_imports_torch(tmp_path, node_install_env, monkeypatch, config):
    env, log = node_install_env
    ns_port, node_port = free_port(), free_port()
    live = "/live/" in config
    overrides = {"source.world.ns_port": ns_port} if live else None
    with LocalFarm(ns_port=ns_port, log_dir=tmp_path / "logs") as local:
        local.start_name_server()
        if live:  # the world service is the control PC's: it runs without the blocker
            local.start_world(free_port())
        for key, value in env.items():
            monkeypatch.setenv(key, value)
        local.start_node(str(REPO / config), port=node_port, finger="index", overrides=overrides)
        reading = _first_reading(node_port, "index")
        monkeypatch.undo()
    node_log = (tmp_path / "logs" / "sensor-index.log").read_text()
    assert not log.exists(), f"a node process imported a refused package:\n{log.read_text()}\n{node_log}"
    assert reading["has_predictions"] and set(reading["predictions"]) >= {"fx_n", "fy_n", "fz_n"}
    assert live or reading["ssim"] is not None  # the live twin takes its reference when asked


def test_a_stale_onnx_export_is_refused_without_torch_by_name(tmp_path, node_install_env):
    """A .pt whose sibling .onnx was exported from other weights: a node install says what to run."""
    env, _log = node_install_env
    folder = tmp_path / "index"
    folder.mkdir()
    for name in ("model.pt", "model.onnx", "model.onnx.json"):
        (folder / name).write_bytes((REPO / "weights" / "index" / name).read_bytes())
    with open(folder / "model.pt", "ab") as fh:
        fh.write(b"\0")  # other bytes than the export was made from
    weights = str(folder / "model.pt")
    code = ("from microtac_farm.node.model.onnx_runtime import onnx_for\n"
            "from microtac_farm.common.errors import WeightsError\n"
            f"try:\n    onnx_for({weights!r})\nexcept WeightsError as exc:\n    print(exc)\n")
    done = subprocess.run([PYTHON, "-c", code], env={**os.environ, **env, "MICROTAC_CACHE": str(tmp_path)},
                          capture_output=True, text=True, timeout=60)
    assert "farm export-onnx --weights" in done.stdout and str(Path(folder / "model.pt")) in done.stdout
