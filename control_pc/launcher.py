"""Start a name server and sensor nodes as local processes (the embedded default, and the tests).

Each node is a real ``farm sensor`` process with a real Pyro5 daemon on 127.0.0.1, exactly what
runs on a Jetson, so killing one with SIGKILL is a node dying mid-grasp.

Example::

    with LocalFarm(ns_port=9090) as lf:
        lf.start_name_server()
        lf.start_node("configs/sensors/index.yaml", port=9102)
"""

from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional

import yaml

from microtac_farm.node.security import CONTROL_TOKEN_ENV


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def wait_port(host: str, port: int, timeout_s: float = 10.0, proc: Optional[subprocess.Popen] = None) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            return False
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return True
        time.sleep(0.02)
    return False


class LocalFarm:
    """Owns the processes it starts; ``close()`` terminates them all (SIGTERM, then SIGKILL).

    ``control_token``: this run's secret, handed to every process it starts in the environment
    (``MICROTAC_CONTROL_TOKEN``); the nodes and the world take state-changing calls only from a
    client that presents it (``microtac_farm.node.security.controller_proxy``)."""

    def __init__(self, host: str = "127.0.0.1", ns_port: int = 9090, log_dir: Optional[Path] = None):
        self.host, self.ns_port = host, ns_port
        self.log_dir = Path(log_dir) if log_dir else None
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        self.ns: Optional[subprocess.Popen] = None
        self.world: Optional[subprocess.Popen] = None
        self.nodes: dict[str, subprocess.Popen] = {}
        self.node_args: dict[str, list[str]] = {}
        self._logs: list = []
        self.control_token = secrets.token_urlsafe(32)

    def _spawn(self, name: str, args: list[str]) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "control_pc.cli", *args]
        env = dict(os.environ, PYTHONUNBUFFERED="1", **{CONTROL_TOKEN_ENV: self.control_token})
        if self.log_dir:
            fh = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 - closed in close()
            self._logs.append(fh)
            return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env)
        return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)

    def start_name_server(self, wait: bool = True) -> subprocess.Popen:
        self.ns = self._spawn("nameserver", ["ns", "--host", self.host, "--port", str(self.ns_port)])
        if wait and not wait_port(self.host, self.ns_port, proc=self.ns):
            raise RuntimeError(f"name server did not come up on {self.host}:{self.ns_port}")
        return self.ns

    def start_world(self, port: int, config: Optional[str] = None, extra: Optional[list[str]] = None,
                    wait: bool = True) -> subprocess.Popen:
        """The simulated world's real-time service (``farm world``)."""
        args = ["world", "--host", self.host, "--port", str(port), "--ns-host", self.host,
                "--ns-port", str(self.ns_port), *(["--config", str(config)] if config else []),
                *(extra or [])]
        self.world = self._spawn("world", args)
        if wait and not wait_port(self.host, port, proc=self.world):
            raise RuntimeError(f"world service did not come up on {self.host}:{port}"
                               f" (exit code {self.world.poll()})")
        return self.world

    def stop_name_server(self, sig: int = signal.SIGTERM) -> None:
        if self.ns is not None:
            self.ns.send_signal(sig)
            self.ns.wait(10)
            self.ns = None

    def start_node(self, config: str, port: int, finger: Optional[str] = None,
                   overrides: Optional[dict] = None, wait: bool = True) -> subprocess.Popen:
        finger = finger or yaml.safe_load(Path(config).read_text())["finger"]
        args = ["sensor", "--config", str(config), "--host", self.host, "--port", str(port),
                "--ns-host", self.host, "--ns-port", str(self.ns_port)]
        for key, value in (overrides or {}).items():
            args += ["--set", f"{key}={yaml.safe_dump(value, default_flow_style=True).strip()}"]
        self.node_args[finger] = args
        proc = self._spawn(f"sensor-{finger}", args)
        self.nodes[finger] = proc
        if wait and not wait_port(self.host, port, proc=proc):
            raise RuntimeError(f"sensor '{finger}' did not come up on {self.host}:{port}"
                               f" (exit code {proc.poll()})")
        return proc

    def restart_node(self, finger: str, wait: bool = True) -> subprocess.Popen:
        args = self.node_args[finger]
        proc = self._spawn(f"sensor-{finger}", args)
        self.nodes[finger] = proc
        port = int(args[args.index("--port") + 1])
        if wait and not wait_port(self.host, port, proc=proc):
            raise RuntimeError(f"sensor '{finger}' did not come back on port {port}")
        return proc

    def kill_node(self, finger: str, sig: int = signal.SIGKILL) -> None:
        proc = self.nodes[finger]
        proc.send_signal(sig)
        proc.wait(10)

    def close(self) -> None:
        """Stop the nodes first (so they can unregister), then the name server."""
        for group in (list(self.nodes.values()), [self.world] if self.world else [],
                      [self.ns] if self.ns else []):
            for p in group:
                if p.poll() is None:
                    p.terminate()
            for p in group:
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)
        for fh in self._logs:
            fh.close()

    def __enter__(self) -> LocalFarm:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
