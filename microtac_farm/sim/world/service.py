"""The world as a Pyro5 service (real-time mode): one process steps the world on the wall clock,
the mock hand and arm command it, and the simulated fingertips (sensor nodes with the twin's live
renderer) ask it for their contacts.

Run it::

    farm world --host 127.0.0.1 --port 9110 --ns-host 127.0.0.1 --ns-port 9090

It registers as ``microtac.world`` (metadata ``microtac.world``) with a fixed object id, like the
sensor nodes, so its URI survives restarts.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from typing import Optional

import Pyro5.api
import Pyro5.errors
import Pyro5.server

from control_pc.hardware.base import HardwareError
from microtac_farm.common.errors import NodeUnreachableError
from microtac_farm.common.timing import CycleTimer
from microtac_farm.node import checks, security
from microtac_farm.node.daemon import Registrar
from microtac_farm.sim.world.api import WorldAPI
from microtac_farm.sim.world.client import WORLD_KIND, WORLD_NAME, find_world, world_proxy  # noqa: F401
from microtac_farm.sim.world.params import WorldParams
from microtac_farm.sim.world.world import World

log = logging.getLogger(__name__)

# the calls that move, reset or advance the world: the controller's alone over the wire
STATE_CHANGING = ("activate_hand", "command_hand", "command_arm_velocity", "command_arm_pose", "stop_arm",
                  "add_rice", "remove_support", "start_leader", "advance", "reset_world")
MAX_REMOTE_ADVANCE_S = 0.1  # a remote advance holds the world's lock for at most this much simulation


# Pyro5's @expose marks only a class's own methods: mark WorldAPI's (a flag on each function;
# in-process use is unchanged) so the service offers all of them.
Pyro5.api.expose(WorldAPI)


@Pyro5.api.expose
@Pyro5.api.behavior(instance_mode="single")
class WorldService(WorldAPI):
    """Every method of ``WorldAPI`` over the wire (plain types in and out)."""

    def ping(self) -> str:
        return WORLD_NAME

    def advance(self, dt_s: float) -> None:
        if security.caller_role() != "local":
            checks.as_float("advance", "dt_s", dt_s, 0.0, MAX_REMOTE_ADVANCE_S)
        WorldAPI.advance(self, dt_s)


def _controller_only(name: str):
    inner = getattr(WorldService, name)

    @functools.wraps(inner)
    def method(self, *args, **kwargs):
        security.require_controller(name, "world")
        return inner(self, *args, **kwargs)

    return method


for _name in STATE_CHANGING:
    setattr(WorldService, _name, _controller_only(_name))


class RealTimeRunner(threading.Thread):
    """Advances the world by the wall-clock time that passed, every ``period_s``."""

    def __init__(self, api: WorldAPI, period_s: float = 0.002, speed: float = 1.0):
        super().__init__(name="world-clock", daemon=True)
        self.api, self.period_s, self.speed = api, period_s, speed
        self.timer = CycleTimer(period_s)
        self._halt = threading.Event()

    def run(self) -> None:
        last = time.monotonic()
        while not self._halt.is_set():
            self.timer.wait()
            now = time.monotonic()
            # after a stall (a loaded machine) catch up by at most 50 ms: the world then runs slow
            # rather than jumping
            self.api.advance(min(now - last, 0.05) * self.speed)
            last = now

    def stop(self) -> None:
        self._halt.set()


class WorldServer:
    """World + real-time clock + Pyro5 daemon + registrar; ``serve()`` until ``stop()``."""

    def __init__(self, params: Optional[WorldParams] = None, host: str = "127.0.0.1", port: int = 9110,
                 ns_host: str = "127.0.0.1", ns_port: int = 9090, period_s: float = 0.002,
                 speed: float = 1.0, tls_dir: Optional[str] = None):
        self.service = WorldService(World(params or WorldParams()))
        security.harden()
        if tls_dir:
            security.enable_tls(tls_dir, "world")
        try:
            self.daemon = security.GuardedDaemon(host=host, port=port,
                                                 control_token=security.control_token_from_env())
        except OSError as exc:
            raise NodeUnreachableError(
                f"world service: cannot listen on {host}:{port} ({exc.strerror})") from exc
        self.uri = str(self.daemon.register(self.service, objectId=WORLD_NAME))
        self.registrar = Registrar(WORLD_NAME, self.uri, {WORLD_KIND}, ns_host, ns_port)
        self.runner = RealTimeRunner(self.service, period_s, speed)
        self._stop = threading.Event()

    def serve(self) -> None:
        self.runner.start()
        self.registrar.start()
        log.info("world serving at %s", self.uri)
        try:
            self.daemon.requestLoop(loopCondition=lambda: not self._stop.is_set())
        finally:
            self.registrar.stop(unregister=True)
            self.runner.stop()
            self.daemon.close()

    def stop(self) -> None:
        self._stop.set()


class WorldClient:
    """The world service from any thread, as the controller: one proxy per calling thread (Pyro5
    proxies belong to the thread that made them), so the control loop's thread and the experiment's
    can both use it. Each proxy presents the run's control token (``token``, default the
    environment's); one idle for longer than the world's idle timeout (which closes it) is replaced
    before its next call."""

    def __init__(self, uri: str, timeout_s: float = 1.0, token: Optional[str] = None):
        self.uri, self.timeout_s, self.token = uri, timeout_s, token
        self._local = threading.local()

    def _proxy(self) -> Pyro5.api.Proxy:
        proxy = getattr(self._local, "proxy", None)
        now = time.monotonic()
        if proxy is not None and now - self._local.used > 0.8 * security.IDLE_TIMEOUT_S:
            proxy._pyroRelease()
            proxy = None
        if proxy is None:
            proxy = self._local.proxy = security.controller_proxy(self.uri, self.token, self.timeout_s)
        self._local.used = now
        return proxy

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)

        def call(*args, **kwargs):
            try:  # the attribute too: a proxy that is not connected connects to look it up
                try:
                    return getattr(self._proxy(), name)(*args, **kwargs)
                except Pyro5.errors.ConnectionClosedError as exc:
                    if not str(exc).startswith("sending"):
                        raise
                    # the world had closed this connection before the call went out, so the call
                    # never reached it: once more on a fresh connection
                    log.warning("world service at %s: %s; calling %s again on a new connection",
                                self.uri, exc, name)
                    self._local.proxy._pyroRelease()
                    self._local.proxy = None
                    return getattr(self._proxy(), name)(*args, **kwargs)
            except Pyro5.errors.CommunicationError as exc:
                raise WorldUnreachableError(f"world service at {self.uri}: {type(exc).__name__}: {exc}"
                                            " (did it die?)") from exc

        return call


class WorldUnreachableError(HardwareError):
    """The world service (the simulated rig's hardware) does not answer: it died or is restarting.
    A Pyro5 proxy connects again on its next call, so a world that is back answers again."""
