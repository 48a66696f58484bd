"""The design card's remote face (capture, process, predict) as a stranger's plain Pyro5 client sees
it: a real name server and a real node process with the shipped model; the client script imports
Pyro5 and numpy and nothing of this project."""

from __future__ import annotations

import doctest
import json
import subprocess
import sys
import textwrap
import time

import pytest

from control_pc.farm.client import discover
from control_pc.launcher import LocalFarm, free_port
from microtac_farm.common.errors import FarmError
from microtac_farm.node import images
from tests.helpers import REPO, write_sensor_config

pytestmark = pytest.mark.slow

PLAIN_CLIENT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import Pyro5.api, Pyro5.errors

    ns_port = int(sys.argv[1])
    ns = Pyro5.api.Proxy(f"PYRO:Pyro.NameServer@127.0.0.1:{ns_port}")
    found = ns.yplookup(meta_all={"microtac.sensor", "finger:index"})
    (name, (uri, meta)), = found.items()
    out = {"name": name}

    def image(payload):
        data = payload["data"]
        if isinstance(data, dict):  # serpent sends bytes as base64
            import serpent
            data = serpent.tobytes(data)
        return np.frombuffer(data, dtype=payload["dtype"]).reshape(payload["shape"])

    def payload(a):
        a = np.ascontiguousarray(a)
        return {"data": a.tobytes(), "shape": list(a.shape), "dtype": str(a.dtype)}

    def refused(call):
        try:
            call()
        except Exception as exc:  # a plain client knows no project error classes
            return f"{type(exc).__name__}: {exc}"
        return None

    with Pyro5.api.Proxy(uri) as node:
        node._pyroTimeout = 10
        raw = node.capture(2.0)
        out["raw_shape"] = raw["shape"]
        out["raw_dtype"] = raw["dtype"]
        out["raw_capture_time_s"] = raw["capture_time_s"]
        newest = image(node.process())
        out["processed_newest_shape"] = list(newest.shape)
        processed = image(node.process(raw))
        out["processed_shape"] = list(processed.shape)
        sent = node.predict(payload(processed))
        again = node.predict(payload(processed))
        out["predict_sent"] = sent
        out["predict_repeatable"] = sent["predictions"] == again["predictions"]
        out["predict_newest"] = node.predict()
        out["wrong_shape"] = refused(lambda: node.predict(payload(processed[:-1])))
        out["wrong_dtype"] = refused(lambda: node.predict(payload(processed.astype(np.float32))))
        bad = payload(processed)
        bad["data"] = bad["data"][:-7]
        out["wrong_size"] = refused(lambda: node.predict(bad))
        out["not_an_image"] = refused(lambda: node.process("a string"))
        out["raw_to_predict"] = refused(lambda: node.predict(raw))
        out["bad_timeout"] = refused(lambda: node.capture(float("nan")))
    ours = ("microtac_farm", "control_pc")
    out["project_imported"] = sorted(m for m in sys.modules if m.split(".")[0] in ours)
    print(json.dumps(out))
""")


@pytest.fixture(scope="module")
def model_node(tmp_path_factory, recording):
    tmp = tmp_path_factory.mktemp("face")
    ns_port, port = free_port(), free_port()
    local = LocalFarm(ns_port=ns_port, log_dir=tmp / "logs")
    local.start_name_server()
    cfg = write_sensor_config(tmp / "index.yaml", "index", recording, port, ns_port,
                              processing={"size": [160, 90], "interpolation": "area"},
                              model={"weights": str(REPO / "weights" / "index" / "model.pt"),
                                     "runtime": "onnx"})
    local.start_node(str(cfg), port=port, finger="index", wait=True)
    try:
        # listening is not yet registered: the stranger finds the node through the name server
        deadline = time.monotonic() + 30
        while "index" not in _registered(ns_port) and time.monotonic() < deadline:
            time.sleep(0.1)
        yield local
    finally:
        local.close()


def _registered(ns_port: int) -> dict:
    try:
        return discover("127.0.0.1", ns_port)
    except FarmError:
        return {}


@pytest.mark.parametrize("serializer", ["serpent", "msgpack"])
def test_a_plain_pyro5_client_captures_processes_and_predicts(model_node, serializer, tmp_path):
    script = tmp_path / "client.py"
    script.write_text(PLAIN_CLIENT)
    # -I: isolated, so neither PYTHONPATH nor the working folder can lend the client our packages
    done = subprocess.run([sys.executable, "-I", str(script), str(model_node.ns_port)],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path,
                          env={"PYRO_SERIALIZER": serializer})
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["project_imported"] == []
    assert out["name"] == "microtac.sensor.index"
    assert out["raw_shape"] == [180, 320, 3] and out["raw_dtype"] == "uint8"  # the recording's frames
    assert out["processed_shape"] == out["processed_newest_shape"] == [90, 160]
    sent = out["predict_sent"]
    assert sorted(sent["predictions"]) == ["alpha_deg", "beta_deg", "fx_n", "fy_n", "fz_n", "z_mm"]
    assert all(isinstance(v, float) for v in sent["predictions"].values())
    assert 0 < sent["ssim"] <= 1 and sent["frame_index"] == -1
    assert out["predict_repeatable"]
    assert out["predict_newest"]["frame_index"] >= 0
    assert "[89, 160]" in out["wrong_shape"] and "[90, 160]" in out["wrong_shape"]
    assert "float32" in out["wrong_dtype"]
    assert "14393 bytes" in out["wrong_size"] and "14400 expected" in out["wrong_size"]
    assert "dict with data, shape and dtype" in out["not_an_image"]
    assert "[180, 320, 3]" in out["raw_to_predict"]
    assert "timeout_s" in out["bad_timeout"]


def test_image_checks_are_documented_by_example():
    assert doctest.testmod(images, optionflags=doctest.ELLIPSIS).failed == 0
