"""The contact-state provider a simulated fingertip's renderer uses to ask the world service
where its object is (the seam of ``microtac_farm.twin.live``).

Sensor config of a fingertip on the world::

    source: {type: simulated, renderer: "microtac_farm.twin.live:make_renderer", rate_hz: 60,
             renderer_args: {provider: "control_pc.world.provider:make_provider",
                             provider_args: {ns_host: 127.0.0.1, ns_port: 9090}}}

The renderer calls ``contact(finger, time_s)`` from its reader thread; this provider owns one proxy
per thread. The contact is re-solved here with the twin's ``solve_contact`` from the world's labels
(elastic shear within the slip distance, so the forces are the world's own).
"""

from __future__ import annotations

import threading
from typing import Optional

from control_pc.world.client import find_world, world_proxy
from microtac_farm.twin.contact import ContactParams, ContactPose, solve_contact


class WorldContactProvider:
    def __init__(self, finger: str, uri: Optional[str] = None, ns_host: str = "127.0.0.1",
                 ns_port: int = 9090, timeout_s: float = 1.0):
        self.finger = finger
        self.uri = uri
        self.ns_host, self.ns_port, self.timeout_s = ns_host, ns_port, timeout_s
        self._local = threading.local()
        self._skin: Optional[dict] = None
        self._proxies: list = []

    def _proxy(self):
        proxy = getattr(self._local, "proxy", None)
        if proxy is None:
            if self.uri is None:
                self.uri = find_world(self.ns_host, self.ns_port)
            proxy = self._local.proxy = world_proxy(self.uri, self.timeout_s)
            self._proxies.append(proxy)
        return proxy

    def contact(self, finger: str, time_s: float):
        proxy = self._proxy()
        if self._skin is None:
            self._skin = proxy.skin_params()
        state = proxy.contact_state(finger)
        pose = ContactPose(z_mm=state["z_mm"], alpha_deg=state["alpha_deg"], beta_deg=state["beta_deg"],
                           x_mm=state["x_mm"], y_mm=state["y_mm"])
        return solve_contact(pose, ContactParams(friction_coefficient=state["friction"], **self._skin))

    def close(self) -> None:
        for p in self._proxies:
            try:
                p._pyroRelease()
            except Exception:  # noqa: BLE001 - a proxy of another thread; it goes with that thread
                pass


def make_provider(finger: str, uri: Optional[str] = None, ns_host: str = "127.0.0.1",
                  ns_port: int = 9090, timeout_s: float = 1.0) -> WorldContactProvider:
    return WorldContactProvider(finger, uri, ns_host, int(ns_port), timeout_s)
