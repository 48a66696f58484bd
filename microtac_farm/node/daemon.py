"""The sensor node: a thin Pyro5 layer over ``VirtualSensor``.

The daemon listens on a fixed address and port and registers the sensor under a fixed object id,
so its URI (``PYRO:microtac.sensor.index@10.0.0.12:9101``) survives restarts and a client's
reconnect finds it again. A registrar thread keeps the name-server entry alive: it registers as soon
as the name server is reachable (a node may start first), re-registers after a name-server restart,
and unregisters on shutdown. A node whose frame source has given up (a camera gone, a world
that stopped answering, too many bad frames in a row) says so in every reading's ``problem`` and in
``info()``, then unregisters and exits with code 3, so that its supervisor (the embedded default's,
systemd's, docker's) starts it again.

Run a node::

    farm sensor --config configs/sensors/index.yaml
"""

from __future__ import annotations

import functools
import logging
import math
import signal
import threading
from typing import Optional

import Pyro5.api
import Pyro5.errors
import Pyro5.server

from microtac_farm.common.errors import AccessDeniedError, FarmError, ImageFormatError, NodeUnreachableError
from microtac_farm.node import checks, security, wire  # noqa: F401  (wire: our errors cross it typed)
from microtac_farm.node.config import SensorConfig
from microtac_farm.node.images import decode_image
from microtac_farm.node.sensor import IMAGE_STAGES, VirtualSensor, image_payload

log = logging.getLogger(__name__)

SENSOR_KIND = "microtac.sensor"  # the name-server metadata every sensor node carries
NS_OBJECT = "Pyro.NameServer"
SOURCE_FAILED_EXIT = 3  # `farm sensor` exits with this when its frame source gave up


def finger_tag(finger: str) -> str:
    return f"finger:{finger}"


def name_server_proxy(host: str, port: int, timeout_s: float = 1.0) -> Pyro5.api.Proxy:
    """A proxy to the name server at an explicit address (no broadcast, no reverse-DNS stall)."""
    proxy = Pyro5.api.Proxy(f"PYRO:{NS_OBJECT}@{host}:{port}")
    proxy._pyroTimeout = timeout_s
    return proxy


PHASES = ("pregrasp", "grasp")  # what the controller tells a node; a reference only in pregrasp
MAX_FRAME_INDEX = 2 ** 62


def _plain_errors(method):
    """Re-raise this project's errors as the builtin a plain Pyro5 client can rebuild."""

    @functools.wraps(method)
    def call(*args, **kwargs):
        try:
            return method(*args, **kwargs)
        except ImageFormatError as exc:
            raise ValueError(f"{type(exc).__name__}: {exc}") from None
        except FarmError as exc:
            raise RuntimeError(f"{type(exc).__name__}: {exc}") from None

    return call


@Pyro5.api.expose
@Pyro5.api.behavior(instance_mode="single")
class SensorService:
    """The remote face of one ``VirtualSensor``. Every method returns plain types and checks each
    argument (``BadArgumentError`` names it); ``capture_reference`` and ``set_phase`` are the
    controller's alone (``AccessDeniedError`` for anyone else), and a reference is taken only in
    the pregrasp phase, once: taking it ends the phase until the controller opens the next."""

    def __init__(self, sensor: VirtualSensor):
        self._sensor = sensor
        self._phase = "pregrasp"  # a node starts with no grasp of its own to spoil
        self._phase_lock = threading.Lock()
        self._stage_lock = threading.Lock()

    def _who(self) -> str:
        return f"sensor '{self._sensor.finger}'"

    def ping(self) -> str:
        return self._sensor.finger

    def read(self) -> dict:
        """The newest reading: finger, frame_index, capture_time_s, node_time_s, ssim, predictions."""
        return self._sensor.read()

    def read_next(self, after_index: int = -1, timeout_s: float = 0.5) -> Optional[dict]:
        """Long-poll: the first reading newer than ``after_index``, or None after ``timeout_s``."""
        after_index = checks.as_int("read_next", "after_index", after_index, -1, MAX_FRAME_INDEX)
        timeout_s = checks.as_float("read_next", "timeout_s", timeout_s, 0.0, MAX_WAIT_S)
        return self._sensor.read_next(after_index, timeout_s)

    def image(self, stage: str = "processed") -> dict:
        """An image as bytes with its shape (stage: raw, processed or reference)."""
        return self._sensor.image(checks.as_choice("image", "stage", stage, IMAGE_STAGES))

    def phase(self) -> str:
        """The grasp phase the controller last set: pregrasp or grasp."""
        return self._phase

    def set_phase(self, phase: str) -> str:
        """The controller says where the grasp is: ``pregrasp`` (the hand open, out of contact: a
        reference may be taken) or ``grasp``. Returns the phase."""
        security.require_controller("set_phase", self._who())
        with self._phase_lock:
            self._phase = checks.as_choice("set_phase", "phase", phase, PHASES)
            return self._phase

    def capture_reference(self) -> dict:
        """Take the current frame as the no-contact reference; returns it. The controller's alone,
        in the pregrasp phase only, and once: the phase becomes ``grasp``."""
        security.require_controller("capture_reference", self._who())
        with self._phase_lock:
            if self._phase != "pregrasp":
                raise AccessDeniedError(
                    f"{self._who()}: capture_reference is refused in the {self._phase!r} phase: a"
                    " reference is taken with the hand open, once per pregrasp (set_phase('pregrasp')"
                    " opens it)")
            image = self._sensor.capture_reference()
            self._phase = "grasp"
        return image_payload(image)

    def info(self) -> dict:
        return self._sensor.info()

    # -- the design card's remote face: capture, process, predict, one stage at a time --------
    # Each takes plain types and answers with plain types; ``process`` and ``predict`` act on the
    # image the caller sends or, given none, on the node's newest frame. One call at a time: a
    # client can cost the node at most one frame's work at once, beside the pipeline. Errors are
    # builtin ValueError (bad argument) or RuntimeError (the node cannot), named in the message, so
    # a client that knows nothing of this project still reads why.
    @_plain_errors
    def capture(self, timeout_s: float = 1.0) -> dict:
        """The camera's next new frame, as it came (``image_payload`` plus ``capture_time_s``)."""
        timeout_s = _bounded_seconds(timeout_s, "capture: timeout_s", MAX_WAIT_S)
        with self._stage_lock:
            frame = self._sensor.capture(timeout_s)
        out = image_payload(frame.image, frame.index)
        out["capture_time_s"] = float(frame.capture_time_s)
        return out

    @_plain_errors
    def process(self, image: Optional[dict] = None) -> dict:
        """Grey, crop, resize: ``image`` (a raw frame's ``image_payload``) or the newest frame."""
        with self._stage_lock:
            if image is None:
                frame, processed = self._sensor.newest()
                return image_payload(processed, frame.index)
            raw = decode_image(image, f"sensor '{self._sensor.finger}': process")
            return image_payload(self._sensor.process(raw))

    @_plain_errors
    def predict(self, image: Optional[dict] = None) -> dict:
        """The model's named predictions and the SSIM for a processed image (the model's input
        shape exactly) or for the newest processed frame: ``{predictions, ssim, frame_index}``."""
        with self._stage_lock:
            if image is None:
                frame, processed = self._sensor.newest()
                index = frame.index
            else:
                size = self._sensor.config.processing.size  # (width, height)
                processed = decode_image(image, f"sensor '{self._sensor.finger}': predict",
                                         shape=(int(size[1]), int(size[0])))
                index = -1
            predictions = self._sensor.predict(processed)
            ssim = self._sensor.similarity(processed) if self._sensor.has_reference else None
        return {"predictions": {k: float(v) for k, v in predictions.items()},
                "ssim": None if ssim is None else float(ssim), "frame_index": int(index)}

    def frames(self, after_index: int = -1, max_n: int = 30) -> list:
        """The processed frames newer than ``after_index`` the node still holds (about 4 s), oldest
        first, at most ``max_n`` (1-120): each ``image_payload`` plus ``capture_time_s`` and
        ``processed_n`` (the node's count of processed frames: a gap is a frame this caller missed).
        A recorder that calls this more often than the buffer turns over misses no frame."""
        out = []
        for index, reading, processed in self._sensor.recent(*_recent_args("frames", after_index, max_n)):
            payload = image_payload(processed, index)
            payload["capture_time_s"] = reading["capture_time_s"]
            payload["processed_n"] = reading["processed_n"]
            out.append(payload)
        return out

    def readings(self, after_index: int = -1, max_n: int = 30) -> list:
        """Every reading newer than ``after_index`` the node still holds (about 4 s), oldest first,
        at most ``max_n`` (1-120): a reader that may not skip one (a replay) calls this."""
        return [dict(reading, node_time_s=reading["capture_time_s"])
                for _i, reading, _p in self._sensor.recent(*_recent_args("readings", after_index, max_n))]


def _recent_args(what: str, after_index, max_n) -> tuple[int, int]:
    if isinstance(after_index, bool) or not isinstance(after_index, int):
        raise ValueError(f"{what}: after_index must be an int, got {type(after_index).__name__}")
    if isinstance(max_n, bool) or not isinstance(max_n, int) or not 1 <= max_n <= 120:
        raise ValueError(f"{what}: max_n must be an int in 1-120, got {str(max_n)[:20]}")
    return after_index, max_n


#: the longest a remote call may block the caller's server thread
MAX_WAIT_S = 5.0


def _bounded_seconds(value, what: str, limit_s: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number of seconds, got {str(value)[:20]}")
    if not 0 <= value <= limit_s:
        raise ValueError(f"{what} must be within 0-{limit_s:g} s, got {value:g}")
    return float(value)


def set_opencv_threads(threads: int) -> None:
    """OpenCV's thread count for this process (``NodeConfig.opencv_threads``; 0 leaves OpenCV's)."""
    if threads > 0:
        import cv2

        cv2.setNumThreads(int(threads))


class Registrar(threading.Thread):
    """Keeps ``name -> uri`` registered in the name server, whenever that is up."""

    def __init__(self, name: str, uri: str, metadata: set, ns_host: str, ns_port: int,
                 retry_s: float = 0.5, check_s: float = 2.0):
        super().__init__(name=f"registrar-{name}", daemon=True)
        self.reg_name, self.uri, self.metadata = name, uri, metadata
        self.ns_host, self.ns_port = ns_host, ns_port
        self.retry_s, self.check_s = retry_s, check_s
        self.registered = threading.Event()
        self._halt = threading.Event()
        self._warned = False

    def run(self) -> None:
        while not self._halt.is_set():
            try:
                with name_server_proxy(self.ns_host, self.ns_port) as ns:
                    current = self._lookup(ns)
                    if current != self.uri:
                        ns.register(self.reg_name, self.uri, metadata=self.metadata)
                        log.info("registered %s -> %s in the name server at %s:%d",
                                 self.reg_name, self.uri, self.ns_host, self.ns_port)
                    self.registered.set()
                    self._warned = False
            except Pyro5.errors.CommunicationError as exc:
                self.registered.clear()
                if not self._warned:
                    log.warning("name server at %s:%d unreachable (%s); retrying every %.1f s",
                                self.ns_host, self.ns_port, exc, self.retry_s)
                    self._warned = True
            self._halt.wait(self.check_s if self.registered.is_set() else self.retry_s)

    def _lookup(self, ns) -> Optional[str]:
        try:
            return str(ns.lookup(self.reg_name))
        except Pyro5.errors.NamingError:
            return None

    def stop(self, unregister: bool = True) -> None:
        self._halt.set()
        if not unregister:
            return
        try:
            with name_server_proxy(self.ns_host, self.ns_port, timeout_s=0.5) as ns:
                if self._lookup(ns) == self.uri:
                    ns.remove(self.reg_name)
                    log.info("unregistered %s", self.reg_name)
        except Pyro5.errors.CommunicationError:
            log.warning("could not unregister %s: name server unreachable", self.reg_name)


class SensorNode:
    """A running node: sensor + Pyro5 daemon + registrar. Use ``serve()`` or as a context manager."""

    def __init__(self, config: SensorConfig, sensor: Optional[VirtualSensor] = None):
        self.config = config
        node = config.node
        set_opencv_threads(node.opencv_threads)
        self.sensor = sensor or VirtualSensor(config)
        security.harden()
        if node.tls_dir:
            security.enable_tls(node.tls_dir, config.finger)
        try:
            self.daemon = security.GuardedDaemon(host=node.host, port=node.port, nathost=node.nat_host,
                                                 natport=node.nat_port,
                                                 control_token=security.control_token_from_env())
        except OSError as exc:
            raise NodeUnreachableError(
                f"sensor '{config.finger}': cannot listen on {node.host}:{node.port} ({exc.strerror});"
                " is another node using that port?") from exc
        self.uri = str(self.daemon.register(SensorService(self.sensor), objectId=config.object_id))
        self.registrar = Registrar(config.object_id, self.uri, {SENSOR_KIND, finger_tag(config.finger)},
                                   node.name_server.host, node.name_server.port,
                                   retry_s=node.register_retry_s)
        self._stop = threading.Event()

    def serve(self) -> Optional[str]:
        """Run until ``stop()`` (or SIGINT/SIGTERM when called from the main thread), or until the
        frame source gives up; returns why it gave up, or None."""
        self.sensor.start()
        self.registrar.start()
        log.info("sensor '%s' serving at %s", self.config.finger, self.uri)
        try:
            self.daemon.requestLoop(
                loopCondition=lambda: not self._stop.is_set() and self.sensor.source_failed is None)
        finally:
            failed = self.sensor.source_failed
            self.shutdown()
        if failed:
            log.error("sensor '%s': its frame source gave up (%s); unregistered, exiting with code %d"
                      " for its supervisor to start it again", self.config.finger, failed, SOURCE_FAILED_EXIT)
        return failed

    def stop(self) -> None:
        self._stop.set()

    def shutdown(self) -> None:
        self.registrar.stop(unregister=True)
        self.sensor.close()
        self.daemon.close()


def run_node(config: SensorConfig, standby: bool = False, ready_fd: Optional[int] = None) -> int:
    """Entry point of ``farm sensor``: serve until SIGINT or SIGTERM; returns an exit code.

    ``standby``: load everything (the model, the source, the imports) but bind nothing, and wait
    for a line ``go`` on stdin before serving: a supervisor keeps one ready per node and a dead
    node's replacement then serves within a fraction of a second of being told (EOF: exit 0).
    ``ready_fd``: a standby writes ``ready`` to this file descriptor once loaded, and closes it."""
    import sys

    try:
        sensor = None
        if standby:
            sensor = VirtualSensor(config)
            log.info("sensor '%s' on standby: waiting for 'go' on stdin", config.finger)
            if ready_fd is not None:
                _say_ready(ready_fd)
            if sys.stdin.readline().strip() != "go":
                return 0
            _undo_nice(config.finger)
        node = SensorNode(config, sensor=sensor)
    except FarmError as exc:
        log.error("%s", exc)
        return 2

    def _on_signal(signum, _frame):
        log.info("signal %d: shutting down sensor '%s'", signum, config.finger)
        node.stop()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    return SOURCE_FAILED_EXIT if node.serve() else 0


def _say_ready(fd: int) -> None:
    import os

    try:
        os.write(fd, b"ready\n")
        os.close(fd)
    except OSError as exc:  # the supervisor stopped listening: it still sends the go or EOF
        log.warning("could not say ready on fd %d: %s", fd, exc)


def _undo_nice(finger: str) -> None:
    """A standby may wait at a lower priority (not to slow the running nodes while it loads);
    serving, it takes back the one its supervisor runs at (``$MICROTAC_SERVE_NICE``, else 0)
    where it is allowed to."""
    import os

    target = int(os.environ.get("MICROTAC_SERVE_NICE", "0"))

    # Linux keeps a nice value per thread: those started while it loaded (the model's, the
    # source's) keep the lower priority unless each is set back
    tasks = os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else ["0"]
    try:
        for tid in tasks:
            try:
                if os.getpriority(os.PRIO_PROCESS, int(tid)) > target:
                    os.setpriority(os.PRIO_PROCESS, int(tid), target)
            except ProcessLookupError:  # a thread that has ended since
                pass
    except (PermissionError, AttributeError) as exc:
        log.warning("sensor '%s' keeps its lower priority (%s)", finger, exc)
