"""The farm client: finds the sensor nodes through the name server and polls each in its own thread.

Each node has one ``NodePoller`` thread that owns its Pyro5 proxy and long-polls ``read_next``, so a
reading reaches the cache as soon as the node has processed its frame. A dropped connection (a node
killed, a cable pulled) marks the node stale at once; the poller reconnects with exponential backoff
to the node's fixed URI, and a discovery thread picks up nodes that (re)register later.

Each finger's URI is pinned: given (``pinned_uris``, from the configs that started the nodes) or
taken at its first discovery. A name-server entry that later points a finger elsewhere (a stranger
registering a fake ``microtac.sensor.<finger>``, or a node moved) is refused with an error in the
log and in ``refused_uris``; the farm keeps reading the pinned node.

Example::

    with SensorFarm("127.0.0.1", 9090) as farm:
        farm.wait_for(["thumb", "index"], timeout_s=5)
        reading = farm.latest("index", max_age_s=0.05)
        reading.forces_n, reading.ssim
        for s in farm.status(): print(s.finger, s.rate_hz, s.age_ms)
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterable
from typing import Optional

import Pyro5.api
import Pyro5.errors

from control_pc.farm.cache import NodeStatus, ReadingCache
from control_pc.farm.reading import Reading
from microtac_farm import FINGERS
from microtac_farm.common.errors import FarmError, NodeUnreachableError, StaleReadingError
from microtac_farm.node import wire
from microtac_farm.node.daemon import SENSOR_KIND, name_server_proxy

log = logging.getLogger(__name__)


def discover(ns_host: str, ns_port: int, timeout_s: float = 1.0) -> dict[str, str]:
    """``{finger: uri}`` of every sensor node registered in the name server."""
    try:
        with name_server_proxy(ns_host, ns_port, timeout_s) as ns:
            found = ns.yplookup(meta_all={SENSOR_KIND}, return_metadata=True)
    except Pyro5.errors.CommunicationError as exc:
        raise NodeUnreachableError(f"name server at {ns_host}:{ns_port} is unreachable ({exc});"
                                   " is `farm ns` running there?") from exc
    out = {}
    for name, (uri, metadata) in found.items():
        fingers = [m.split(":", 1)[1] for m in metadata if m.startswith("finger:")]
        out[fingers[0] if fingers else name] = str(uri)
    return out


def uris_from_configs(folder: str) -> dict[str, str]:
    """``{finger: uri}`` from the sensor configs that run the nodes (their fixed address, port and
    object id): the URIs the farm pins before it asks the name server."""
    from pathlib import Path

    from microtac_farm.node.config import load_sensor_config

    out = {}
    for finger in FINGERS:
        cfg = load_sensor_config(Path(folder) / f"{finger}.yaml")
        node = cfg.node
        out[finger] = f"PYRO:{cfg.object_id}@{node.nat_host or node.host}:{node.nat_port or node.port}"
    return out


def _address(uri: str) -> str:
    return uri.split("@", 1)[-1] if "@" in uri else uri


class NodePoller(threading.Thread):
    def __init__(self, finger: str, uri: str, cache: ReadingCache, serializer: str,
                 poll_timeout_s: float, call_timeout_s: float, backoff_s: tuple[float, float]):
        super().__init__(name=f"poll-{finger}", daemon=True)
        self.finger, self.uri, self.cache = finger, uri, cache
        self.serializer = serializer
        self.poll_timeout_s, self.call_timeout_s = poll_timeout_s, call_timeout_s
        self.backoff_s = backoff_s
        self._halt = threading.Event()

    def stop(self) -> None:
        self._halt.set()

    def _connect(self) -> Pyro5.api.Proxy:
        proxy = Pyro5.api.Proxy(self.uri)
        proxy._pyroSerializer = self.serializer
        proxy._pyroTimeout = self.poll_timeout_s + self.call_timeout_s
        proxy._pyroBind()
        return proxy

    def run(self) -> None:
        delay = self.backoff_s[0]
        while not self._halt.is_set():
            proxy = None
            try:
                proxy = self._connect()
                self.cache.set_connected(self.finger, _address(self.uri))
                log.info("sensor '%s' connected at %s", self.finger, _address(self.uri))
                delay = self.backoff_s[0]
                index = -1
                while not self._halt.is_set():
                    data = proxy.read_next(index, self.poll_timeout_s)
                    if data is None:
                        continue
                    reading = Reading.from_wire(data)
                    index = reading.frame_index
                    self.cache.update(reading)
            except Pyro5.errors.CommunicationError as exc:
                reason = f"node at {_address(self.uri)} unreachable: {type(exc).__name__}: {exc}"
            except FarmError as exc:  # the node answered with an error (e.g. its camera stopped)
                reason = f"node error: {exc}"
            except (KeyError, TypeError, ValueError) as exc:  # a reply we cannot read
                reason = f"malformed reading from {_address(self.uri)}: {exc!r}"
            finally:
                if proxy is not None:
                    proxy._pyroRelease()
            if self._halt.is_set():
                break
            self.cache.set_disconnected(self.finger, reason)
            log.warning("sensor '%s': %s; retrying in %.0f ms", self.finger, reason, delay * 1e3)
            self._halt.wait(delay)
            delay = min(delay * 2, self.backoff_s[1])


class SensorFarm:
    """All sensor nodes of one name server. Thread-safe reads; start/close from one thread.

    A poller that lost its node tries again after 20 ms, doubling up to 0.25 s: a restarted node
    is read again within a quarter of a second of listening."""

    def __init__(self, ns_host: str = "127.0.0.1", ns_port: int = 9090,
                 serializer: str = wire.DEFAULT_SERIALIZER, stale_after_s: float = 0.1,
                 poll_timeout_s: float = 0.5, call_timeout_s: float = 1.0,
                 backoff_s: tuple[float, float] = (0.02, 0.25), discovery_period_s: float = 0.5,
                 pinned_uris: Optional[dict[str, str]] = None):
        if serializer not in wire.SERIALIZERS:
            raise ValueError(f"serializer {serializer!r} is not one of {wire.SERIALIZERS}")
        self.ns_host, self.ns_port = ns_host, ns_port
        self.serializer = serializer
        self.cache = ReadingCache(stale_after_s=stale_after_s)
        self._poll = dict(poll_timeout_s=poll_timeout_s, call_timeout_s=call_timeout_s,
                          backoff_s=backoff_s)
        self.discovery_period_s = discovery_period_s
        self._pollers: dict[str, NodePoller] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._discovery: Optional[threading.Thread] = None
        self.ns_error: Optional[str] = None
        self.pinned_uris: dict[str, str] = dict(pinned_uris or {})
        self.refused_uris: dict[str, str] = {}  # finger -> the error about the URI last refused

    # -- life cycle -----------------------------------------------------------------------------
    def start(self) -> SensorFarm:
        self.refresh()
        self._discovery = threading.Thread(target=self._discover_loop, name="farm-discovery",
                                           daemon=True)
        self._discovery.start()
        return self

    def close(self) -> None:
        self._stop.set()
        with self._lock:
            pollers = list(self._pollers.values())
        for p in pollers:
            p.stop()
        for p in pollers:
            p.join(self._poll["poll_timeout_s"] + self._poll["call_timeout_s"] + 0.5)
        if self._discovery is not None:
            self._discovery.join(2.0)

    def __enter__(self) -> SensorFarm:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def refresh(self) -> dict[str, str]:
        """Ask the name server now; start a poller for each new finger at its pinned URI."""
        try:
            found = discover(self.ns_host, self.ns_port)
            self.ns_error = None
        except NodeUnreachableError as exc:
            if self.ns_error is None:
                log.warning("%s", exc)
            self.ns_error = str(exc)
            return {}
        with self._lock:
            for finger, listed in found.items():
                uri = self.pinned_uris.setdefault(finger, listed)
                if listed != uri:
                    self._refuse(finger, listed, uri)
                poller = self._pollers.get(finger)
                if poller is not None and poller.uri == uri and poller.is_alive():
                    continue
                if poller is not None:
                    poller.stop()
                self._pollers[finger] = NodePoller(finger, uri, self.cache, self.serializer, **self._poll)
                self.cache.set_disconnected(finger, "connecting", address=_address(uri))
                self._pollers[finger].start()
        return found

    def _refuse(self, finger: str, listed: str, pinned: str) -> None:
        message = (f"sensor '{finger}': the name server at {self.ns_host}:{self.ns_port} lists {listed},"
                   f" not its pinned {pinned}; refusing to follow it (a stranger's registration, or the"
                   " node moved: then restart the control PC or pin the new URI)")
        if self.refused_uris.get(finger) != message:
            log.error("%s", message)
        self.refused_uris[finger] = message

    def _discover_loop(self) -> None:
        while not self._stop.wait(self.discovery_period_s):
            self.refresh()

    # -- reading --------------------------------------------------------------------------------
    @property
    def fingers(self) -> list[str]:
        """Discovered fingers, thumb to little (then any others by name)."""
        with self._lock:
            names = list(self._pollers)
        order = {f: i for i, f in enumerate(FINGERS)}
        return sorted(names, key=lambda f: (order.get(f, len(order)), f))

    def wait_for(self, fingers: Iterable[str], timeout_s: float = 5.0) -> bool:
        """Block until every finger has a fresh reading; False on timeout."""
        deadline = time.monotonic() + timeout_s
        fingers = list(fingers)
        while time.monotonic() < deadline:
            if all(not self.cache.status(f).stale for f in fingers):
                return True
            time.sleep(0.01)
        return False

    def latest(self, finger: str, max_age_s: Optional[float] = None) -> Reading:
        """The newest reading of ``finger``; ``StaleReadingError`` if it is older than ``max_age_s``
        (default: the farm's ``stale_after_s``) or its node is unreachable."""
        status = self.cache.status(finger)
        limit = self.cache.stale_after_s if max_age_s is None else max_age_s
        if status.reading is None or not status.connected or status.age_ms > limit * 1e3 or \
                status.reading.problem:
            why = status.reason or (
                f"newest reading is {status.age_ms:.0f} ms old (limit {limit * 1e3:.0f} ms)")
            raise StaleReadingError(f"sensor '{finger}' ({status.address or 'not found'}): {why}")
        return status.reading

    def snapshot(self, fingers: Iterable[str], max_age_s: Optional[float] = None) -> dict[str, Reading]:
        """``latest`` for several fingers at once (raises on the first stale one)."""
        return {f: self.latest(f, max_age_s) for f in fingers}

    def status(self) -> list[NodeStatus]:
        now = time.monotonic()
        return [self.cache.status(f, now) for f in self.fingers]
