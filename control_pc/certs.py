"""``farm certs OUT_DIR``: the farm's certificate authority and one certificate per process.

One CA (``ca.crt``, ``ca.key``) signs a certificate for each of the five sensor nodes (``thumb``,
``index``, ...), the name server (``ns``), the controller (``controller``) and, with
``--world-host``, the simulated world (``world``). Each certificate's subject alternative names are
the address its process listens on (read from the rig's sensor configs, or given), because a TLS
client checks the address it connected to against them. Every certificate serves both ways
(server and client authentication): a node is a server to the control PC and a client of the name
server. The controller's common name, ``microtac.controller``, is what the nodes and the world let
change their state.

A second run with the same OUT_DIR keeps its CA and issues fresh certificates from it (a new node,
a changed address), so the other processes' certificates stay valid.

Examples::

    farm certs tls/                                  # the rig's addresses from configs/sensors/rig
    farm certs tls/ --node index=10.0.0.22           # one node moved
    farm certs /tmp/tls --host 127.0.0.1             # everything on this machine (tests)
"""

from __future__ import annotations

import datetime
import ipaddress
import logging
import os
from pathlib import Path
from typing import Optional

import yaml

from microtac_farm import FINGERS
from microtac_farm.common.errors import ConfigError
from microtac_farm.node.security import CONTROLLER_CN

log = logging.getLogger(__name__)
REPO = Path(__file__).resolve().parents[1]
COMMON_NAMES = {"ns": "microtac.ns", "controller": CONTROLLER_CN, "world": "microtac.world",
                **{f: f"microtac.sensor.{f}" for f in FINGERS}}


def _crypto():
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError as exc:
        raise ConfigError("farm certs needs the `cryptography` package: pip install"
                          " 'microtac-farm[tls]'") from exc
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def rig_hosts(configs_dir: Path) -> dict[str, str]:
    """``{name: address}`` of the nodes and the name server in a folder of sensor configs."""
    hosts: dict[str, str] = {}
    for finger in FINGERS:
        path = configs_dir / f"{finger}.yaml"
        if not path.is_file():
            raise ConfigError(f"{path} is missing: give the node's address with --node {finger}=HOST")
        node = (yaml.safe_load(path.read_text()) or {}).get("node", {}) or {}
        hosts[finger] = str(node.get("host", "127.0.0.1"))
        hosts.setdefault("ns", str((node.get("name_server") or {}).get("host", "127.0.0.1")))
    return hosts


def _san(x509, hosts: list[str]):
    names = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def _write_key(path: Path, key, serialization) -> None:
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def _load_or_make_ca(out: Path, days: int):
    x509, hashes, serialization, ec, _eku, NameOID = _crypto()
    crt, key_path = out / "ca.crt", out / "ca.key"
    if crt.is_file() and key_path.is_file():
        ca_key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
        return x509.load_pem_x509_certificate(crt.read_bytes()), ca_key, False
    ca_key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "microtac-farm"),
                      x509.NameAttribute(NameOID.COMMON_NAME, "microtac-farm CA")])
    now = datetime.datetime.now(datetime.timezone.utc)
    ca = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=5))
          .not_valid_after(now + datetime.timedelta(days=days))
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False, key_agreement=False,
                                       key_cert_sign=True, crl_sign=True, encipher_only=False,
                                       decipher_only=False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .sign(ca_key, hashes.SHA256()))
    crt.write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    _write_key(key_path, ca_key, serialization)
    return ca, ca_key, True


def issue(out: Path, ca, ca_key, name: str, hosts: list[str], days: int) -> Path:
    """``name.crt`` / ``name.key`` signed by the CA, valid for ``hosts``."""
    x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID = _crypto()
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    subject = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "microtac-farm"),
                         x509.NameAttribute(NameOID.COMMON_NAME, COMMON_NAMES.get(name, name))])
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(ca.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(_san(x509, hosts), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    path = out / f"{name}.crt"
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(out / f"{name}.key", key, serialization)
    return path


def make_certs(out_dir: str | Path, hosts: dict[str, str], days: int = 825,
               extra_sans: Optional[list[str]] = None) -> dict[str, list[str]]:
    """The CA (kept if ``out_dir`` has one) and a certificate for each ``name -> address``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ca, ca_key, made = _load_or_make_ca(out, days=max(days, 3650))
    log.info("%s the farm's CA in %s", "made" if made else "kept", out)
    issued = {}
    for name, host in hosts.items():
        sans = [host, *(extra_sans or [])]
        issue(out, ca, ca_key, name, sans, days)
        issued[name] = sans
    return issued


def run_certs(args) -> int:
    hosts: dict[str, str] = {}
    if args.host:
        hosts = {f: args.host for f in FINGERS} | {"ns": args.host}
    else:
        hosts = rig_hosts(Path(args.configs))
    for item in args.node or []:
        finger, sep, host = item.partition("=")
        if not sep or finger not in FINGERS or not host:
            raise ConfigError(f"--node {item!r}: expected FINGER=HOST, FINGER one of {', '.join(FINGERS)}")
        hosts[finger] = host
    if args.ns_host:
        hosts["ns"] = args.ns_host
    hosts["controller"] = args.controller_host or args.host or hosts["ns"]
    if args.world_host or args.host:
        hosts["world"] = args.world_host or args.host
    issued = make_certs(args.out_dir, hosts, days=args.days, extra_sans=args.san)
    for name, sans in issued.items():
        print(f"{name:<11} {COMMON_NAMES.get(name, name):<24} {', '.join(sans)}")
    print(f"wrote {args.out_dir}/: ca.crt, ca.key and NAME.crt / NAME.key for each above."
          " Copy ca.crt with each process's own pair to its machine; keep ca.key off the rig.")
    return 0


def register(subparsers) -> None:
    c = subparsers.add_parser("certs", help="make the farm's CA and a TLS certificate per node, name"
                                            " server and controller")
    c.add_argument("out_dir", help="folder to write (its CA is kept if it has one)")
    c.add_argument("--configs", default=str(REPO / "configs" / "sensors" / "rig"),
                   help="sensor configs to read the nodes' and the name server's addresses from")
    c.add_argument("--host", default=None, help="every process on this one address (e.g. 127.0.0.1)")
    c.add_argument("--node", action="append", metavar="FINGER=HOST", help="a node's address (repeatable)")
    c.add_argument("--ns-host", default=None, help="the name server's address")
    c.add_argument("--controller-host", default=None, help="the control PC's address (default: the name"
                                                           " server's)")
    c.add_argument("--world-host", default=None, help="also a certificate for the simulated world here")
    c.add_argument("--san", action="append", default=None, metavar="NAME_OR_IP",
                   help="one more subject alternative name on every certificate (repeatable)")
    c.add_argument("--days", type=int, default=825, help="validity of each certificate (the CA: 10 years)")
    c.set_defaults(func=run_certs)
