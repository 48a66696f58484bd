"""Finding and calling the world service, without the world: what a simulated fingertip's node
imports (Pyro5 only; the world's physics and scipy stay in the world service's process).

    uri = find_world("127.0.0.1", 9090)
    world_proxy(uri).contact_state("index")   # {'z_mm': ..., 'friction': ...}
"""

from __future__ import annotations

import time

import Pyro5.api

from microtac_farm.common.errors import NodeUnreachableError

WORLD_NAME = "microtac.world"
WORLD_KIND = "microtac.world"


def world_proxy(uri: str, timeout_s: float = 1.0) -> Pyro5.api.Proxy:
    proxy = Pyro5.api.Proxy(uri)
    proxy._pyroTimeout = timeout_s
    proxy._pyroSerializer = "msgpack"
    return proxy


def find_world(ns_host: str, ns_port: int, timeout_s: float = 10.0) -> str:
    """The world's URI from the name server, waiting up to ``timeout_s`` for it to register."""
    from microtac_farm.node.daemon import name_server_proxy

    deadline = time.monotonic() + timeout_s
    last = ""
    while time.monotonic() < deadline:
        try:
            with name_server_proxy(ns_host, ns_port) as ns:
                return str(ns.lookup(WORLD_NAME))
        except Exception as exc:  # noqa: BLE001 - name server down or world not yet registered
            last = str(exc)
        time.sleep(0.1)
    raise NodeUnreachableError(f"no world service registered in the name server at {ns_host}:{ns_port}"
                               f" after {timeout_s:.0f} s ({last}); is `farm world` running?")
