"""The contact-state provider of a simulated fingertip on the world service: its renderer
(``microtac_farm.sim.twin.live.TwinRenderer``) asks it where its object is.

Sensor config of a fingertip on the world::

    source: {type: simulated, rate_hz: 60, world: {ns_host: 127.0.0.1, ns_port: 9090}}

The renderer calls ``contact(finger, time_s)`` from its reader thread; this provider owns one proxy
per thread. The contact is the one the world solved, rebuilt from plain types, not solved again.
"""

from __future__ import annotations

import threading
from typing import Optional

from microtac_farm.sim.twin.contact import Contact, contact_from_dict
from microtac_farm.sim.world.client import find_world, world_proxy


class WorldContactProvider:
    def __init__(self, finger: str, uri: Optional[str] = None, ns_host: str = "127.0.0.1",
                 ns_port: int = 9090, timeout_s: float = 1.0):
        self.finger = finger
        self.uri = uri
        self.ns_host, self.ns_port, self.timeout_s = ns_host, ns_port, timeout_s
        self._local = threading.local()
        self._proxies: list = []

    def _proxy(self):
        proxy = getattr(self._local, "proxy", None)
        if proxy is None:
            if self.uri is None:
                self.uri = find_world(self.ns_host, self.ns_port)
            proxy = self._local.proxy = world_proxy(self.uri, self.timeout_s)
            self._proxies.append(proxy)
        return proxy

    def contact(self, finger: str, time_s: float) -> Contact:
        return contact_from_dict(self._proxy().contact_state(finger))

    def close(self) -> None:
        for p in self._proxies:
            try:
                p._pyroRelease()
            except Exception:  # noqa: BLE001 - a proxy of another thread; it goes with that thread
                pass

