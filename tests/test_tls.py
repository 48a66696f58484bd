"""Mutual TLS with ``farm certs``: a real name server and a real node on 127.0.0.1 with TLS on, and
clients in their own processes (Pyro5's TLS settings are process-wide): none, a TLS client with no
certificate, one with a certificate of another CA, a node's certificate and the controller's."""

from __future__ import annotations

import json
import subprocess

import pytest

from control_pc.launcher import LocalFarm, free_port
from tests.helpers import PYTHON, write_sensor_config

pytest.importorskip("cryptography")

CLIENT = r"""
import json, sys
import Pyro5.api, Pyro5.errors
from Pyro5 import config
from microtac_farm.node import security
mode, tls, other, ns_port, node_uri = sys.argv[1:]
if mode == "no-cert":
    config.SSL, config.SSL_CACERTS = True, tls + "/ca.crt"
elif mode == "other-ca":
    security.enable_tls(other, "controller")
    config.SSL_CACERTS = tls + "/ca.crt"  # it trusts the farm's servers; they do not trust it
elif mode != "plain":
    security.enable_tls(tls, mode)
out = {}
def attempt(key, fn):
    try:
        out[key] = ["ok", str(fn())]
    except Exception as exc:
        out[key] = [type(exc).__name__, str(exc)[:200]]
def ns_lookup():
    with Pyro5.api.Proxy(f"PYRO:Pyro.NameServer@127.0.0.1:{ns_port}") as ns:
        ns._pyroTimeout = 3
        return ns.lookup("microtac.sensor.index")
def node_call(method):
    def call():
        with Pyro5.api.Proxy(node_uri) as node:
            node._pyroTimeout = 3
            return getattr(node, method)()
    return call
attempt("ns", ns_lookup)
attempt("ping", node_call("ping"))
if out["ns"][0] == "ok" or mode != "controller":  # one reference a pregrasp: the controller's waits
    attempt("capture", node_call("capture_reference"))
else:
    out["capture"] = ["not tried", "the name server had no entry yet"]
print(json.dumps(out))
"""


def _client(mode: str, tls, other, ns_port: int, node_uri: str) -> dict:
    out = subprocess.run([PYTHON, "-c", CLIENT, mode, str(tls), str(other), str(ns_port), node_uri],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_only_holders_of_the_farms_certificates_get_in(tmp_path, recording):
    from control_pc.certs import make_certs

    tls, other = tmp_path / "tls", tmp_path / "other"
    subprocess.run([PYTHON, "-m", "control_pc.cli", "certs", str(tls), "--host", "127.0.0.1"], check=True,
                   capture_output=True, timeout=60)
    make_certs(other, {"controller": "127.0.0.1"})  # a stranger's own CA, the same names
    ns_port, node_port = free_port(), free_port()
    node_uri = f"PYRO:microtac.sensor.index@127.0.0.1:{node_port}"
    with LocalFarm(ns_port=ns_port, log_dir=tmp_path / "logs") as local:
        local.start_name_server(extra=["--tls", str(tls)])
        cfg = write_sensor_config(tmp_path / "index.yaml", "index", recording, node_port, ns_port,
                                  node={"tls_dir": str(tls)})
        local.start_node(str(cfg), port=node_port, finger="index")
        controller = _client("controller", tls, other, ns_port, node_uri)
        for _ in range(20):  # the node registers over TLS as soon as it is up
            if controller["ns"][0] == "ok":
                break
            controller = _client("controller", tls, other, ns_port, node_uri)
        assert controller["ns"] == ["ok", node_uri], controller
        assert controller["ping"] == ["ok", "index"]
        assert controller["capture"][0] == "ok"  # the controller's certificate: a reference
        node = _client("thumb", tls, other, ns_port, node_uri)  # another node's certificate
        assert node["ping"] == ["ok", "index"]
        assert node["capture"][0] == "AccessDeniedError", node
        for mode in ("plain", "no-cert", "other-ca"):
            refused = _client(mode, tls, other, ns_port, node_uri)
            for key in ("ns", "ping", "capture"):
                assert refused[key][0] in ("CommunicationError", "ConnectionClosedError"), (mode, refused)


@pytest.mark.slow
def test_certs_carry_the_rigs_addresses_and_a_second_run_keeps_the_ca(tmp_path):
    import ipaddress

    from cryptography import x509

    from control_pc.certs import rig_hosts
    from tests.helpers import REPO

    hosts = rig_hosts(REPO / "configs" / "sensors" / "rig")
    assert hosts["index"] == "10.0.0.12" and hosts["ns"] == "10.0.0.1"
    subprocess.run([PYTHON, "-m", "control_pc.cli", "certs", str(tmp_path)], check=True, capture_output=True,
                   timeout=60)
    ca_before = (tmp_path / "ca.crt").read_bytes()
    subprocess.run([PYTHON, "-m", "control_pc.cli", "certs", str(tmp_path), "--node", "index=10.0.0.22"],
                   check=True, capture_output=True, timeout=60)
    assert (tmp_path / "ca.crt").read_bytes() == ca_before
    cert = x509.load_pem_x509_certificate((tmp_path / "index.crt").read_bytes())
    sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert sans.get_values_for_type(x509.IPAddress) == [ipaddress.ip_address("10.0.0.22")]
    cn = cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value
    assert cn == "microtac.sensor.index"
    assert (tmp_path / "index.key").stat().st_mode & 0o077 == 0  # only its owner reads a key
