"""Start a name server, the world and sensor nodes as local processes (the embedded default, and
the tests), and keep them running.

Each node is a real ``farm sensor`` process with a real Pyro5 daemon on 127.0.0.1, exactly what
runs on a Jetson, so killing one with SIGKILL is a node dying mid-grasp.

**Supervision** (``LocalFarm(supervise=RestartPolicy())``): a thread watches every child; one that
exits without being asked to is started again with the same arguments (the same port, so the same
URI), at once the first time and after a growing delay after that (``RestartPolicy``), at most
``max_restarts`` times per service. Each death and restart is logged and kept in ``events``;
``failed`` names a service whose restarts are spent.

**No orphans.** Every child runs in its own process group (a Ctrl-C at the terminal reaches only
the parent, which stops them in order) and is asked by the kernel to take SIGTERM when the parent
dies (``prctl(PR_SET_PDEATHSIG)``), SIGKILL of the parent included. The kernel sends it when the
*thread* that started the child ends: the main thread, or the supervisor, which lives as long as
the farm. ``close()`` stops them all (SIGTERM, then SIGKILL) and never raises.

Example::

    with LocalFarm(ns_port=9090, supervise=RestartPolicy()) as lf:
        lf.start_name_server()
        lf.start_node("configs/sensors/index.yaml", port=9102)
        ...
        lf.events  # [ServiceEvent(service="node 'index'", ...), ...]
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import logging
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import yaml

from microtac_farm.common.errors import NodeUnreachableError
from microtac_farm.node.security import CONTROL_TOKEN_ENV

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1
_LIBC = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True) \
    if sys.platform.startswith("linux") else None


def _child_setup(parent_pid: int) -> None:
    """In the child, between fork and exec: its own process group, and SIGTERM when the parent
    dies. If the parent died before the prctl took effect, the child exits at once."""
    os.setpgid(0, 0)
    if _LIBC is not None:
        _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent_pid:
            os._exit(1)


@contextlib.contextmanager
def interrupts_deferred():
    """Ctrl-C (SIGINT) and SIGTERM wait until the block ends: a child started in it is on the books
    before the interrupt is raised. Without this, one raised inside ``Popen`` (after the fork) leaves
    a process that nobody stops. Only the main thread takes signals; elsewhere this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in before:
        signal.signal(s, lambda signum, _frame: pending.append(signum))
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
        if pending:
            handler = before[pending[0]]
            if callable(handler):
                handler(pending[0], None)
            elif handler == signal.SIG_DFL:
                os.kill(os.getpid(), pending[0])


@dataclass(frozen=True)
class RestartPolicy:
    """How a supervised service is brought back: at once the first time, then after
    ``backoff_first_s`` doubling up to ``backoff_max_s``; at most ``max_restarts`` times a run."""

    max_restarts: int = 5
    backoff_first_s: float = 0.5
    backoff_max_s: float = 5.0
    poll_s: float = 0.02  # how often the supervisor looks
    # keep a loaded node ready beside each node (``farm sensor --standby``): a dead node's
    # replacement then serves within a fraction of a second instead of after its start-up
    standby_nodes: bool = False

    def __post_init__(self) -> None:
        if int(self.max_restarts) < 0:
            raise ValueError(f"max_restarts must be >= 0, got {self.max_restarts}")
        if not (0 < self.backoff_first_s <= self.backoff_max_s):
            raise ValueError(f"need 0 < backoff_first_s <= backoff_max_s, got {self.backoff_first_s},"
                             f" {self.backoff_max_s}")
        if not 0 < self.poll_s <= 1:
            raise ValueError(f"poll_s must be in (0, 1] s, got {self.poll_s}")

    def delay_s(self, attempt: int) -> float:
        """The wait before restart number ``attempt`` (1, 2, ...)."""
        if attempt <= 1:
            return 0.0
        return min(self.backoff_max_s, self.backoff_first_s * 2 ** (attempt - 2))


@dataclass
class ServiceEvent:
    """One death of a supervised service and what followed (times: ``time.monotonic()``)."""

    service: str  # "node 'ring'", "world", "name server"
    pid: int
    exit_code: Optional[int]  # negative: killed by that signal
    died_at_s: float  # when the supervisor saw it gone (within poll_s of the death)
    attempt: int = 0  # which restart this is (0: none, the restarts were spent)
    restarted_at_s: Optional[float] = None  # the new process started
    up_at_s: Optional[float] = None  # the new process listens on its port
    new_pid: Optional[int] = None

    @property
    def restart_s(self) -> Optional[float]:
        """Seconds from the death to the new process listening (its start-up included)."""
        return None if self.up_at_s is None else self.up_at_s - self.died_at_s

    def describe(self, t0_s: float = 0.0) -> str:
        how = (f"killed by signal {-self.exit_code}" if self.exit_code is not None and self.exit_code < 0
               else f"exit code {self.exit_code}")
        text = f"{self.service} died at t={self.died_at_s - t0_s:.1f} s ({how})"
        if self.attempt == 0:
            return text + "; its restarts were spent, it stays down"
        if self.up_at_s is not None:
            return text + f", restarted after {self.restart_s:.1f} s (restart {self.attempt})"
        if self.restarted_at_s is not None:
            return text + f", restarted (restart {self.attempt}), not listening yet"
        return text + f", restart {self.attempt} pending"


@dataclass
class _Service:
    key: str  # "ns", "world", "node:<finger>"
    label: str
    args: list
    port: int
    proc: subprocess.Popen
    restarts: int = 0
    expected_exit: bool = False  # stopped on purpose: not restarted
    restart_at_s: Optional[float] = None
    pending: Optional[ServiceEvent] = None  # restarted, waiting for its port
    history: list = field(default_factory=list)
    standby: Optional[subprocess.Popen] = None  # a node loaded and waiting (RestartPolicy.standby_nodes)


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
    client that presents it (``microtac_farm.node.security.controller_proxy``).

    ``supervise``: restart children that die (``RestartPolicy``); None (the tests of a node's
    death) leaves them dead."""

    def __init__(self, host: str = "127.0.0.1", ns_port: int = 9090, log_dir: Optional[Path] = None,
                 supervise: Optional[RestartPolicy] = None):
        self.host, self.ns_port = host, ns_port
        self.log_dir = Path(log_dir) if log_dir else None
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        self.node_args: dict[str, list[str]] = {}
        self.policy = supervise
        self.events: list[ServiceEvent] = []
        self._services: dict[str, _Service] = {}
        self._logs: list = []
        self._ready_fds: dict = {}  # standby pid -> the read end of its "ready" pipe
        self._lock = threading.RLock()
        self._halt = threading.Event()
        self._supervisor: Optional[threading.Thread] = None
        self._closed = False
        self.start_timeout_s = 60.0  # for a process to listen (a loaded machine imports slowly)
        self.control_token = secrets.token_urlsafe(32)

    def _see(self, log_name: str) -> str:
        return f"; see {self.log_dir / (log_name + '.log')}" if self.log_dir else ""

    # ---- the children, as before ----------------------------------------------------------
    @property
    def ns(self) -> Optional[subprocess.Popen]:
        svc = self._services.get("ns")
        return None if svc is None or svc.expected_exit else svc.proc

    @property
    def world(self) -> Optional[subprocess.Popen]:
        svc = self._services.get("world")
        return None if svc is None else svc.proc

    @property
    def nodes(self) -> dict[str, subprocess.Popen]:
        return {k.split(":", 1)[1]: s.proc for k, s in self._services.items() if k.startswith("node:")}

    @property
    def failed(self) -> list[str]:
        """The services that died with their restarts spent (e.g. ``["node 'ring'"]``)."""
        with self._lock:
            return [e.service for e in self.events if e.attempt == 0]

    def restarts(self) -> dict[str, int]:
        with self._lock:
            return {s.label: s.restarts for s in self._services.values()}

    def _spawn(self, name: str, args: list[str], standby: bool = False, nice: int = 0) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "control_pc.cli", *args, *(["--standby"] if standby else [])]
        env = dict(os.environ, PYTHONUNBUFFERED="1", **{CONTROL_TOKEN_ENV: self.control_token})
        if nice and os.name == "posix":  # a standby serves, once told, at the launcher's priority
            env["MICROTAC_SERVE_NICE"] = str(os.getpriority(os.PRIO_PROCESS, 0))
        parent = os.getpid()

        def setup() -> None:
            _child_setup(parent)
            if nice:
                os.nice(nice)

        stdin = subprocess.PIPE if standby else subprocess.DEVNULL
        out = subprocess.DEVNULL
        if self.log_dir:
            out = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 - closed in close()
            self._logs.append(out)
        ready_r = ready_w = None
        if standby:  # it says "ready" on this pipe once loaded (``wait_standbys``)
            ready_r, ready_w = os.pipe()
            cmd += ["--ready-fd", str(ready_w)]
        try:
            proc = subprocess.Popen(cmd, stdin=stdin, stdout=out, stderr=subprocess.STDOUT, env=env,
                                    preexec_fn=setup if os.name == "posix" else None,
                                    pass_fds=(ready_w,) if standby else ())
        except BaseException:
            if standby:
                os.close(ready_r)
            raise
        finally:
            if standby:
                os.close(ready_w)
        if standby:
            self._ready_fds[proc.pid] = ready_r
        return proc

    def _forget_ready(self, proc: subprocess.Popen) -> None:
        fd = self._ready_fds.pop(proc.pid, None)
        if fd is not None:
            os.close(fd)

    def wait_standbys(self, timeout_s: float = 60.0) -> int:
        """Block until every standby has loaded (said "ready") or died, at most ``timeout_s``;
        returns how many are ready. A run starts its trials after this: five standbys loading take
        seconds of CPU, which would otherwise be taken from the nodes and the loop of the first
        trial."""
        import select

        with self._lock:
            waiting = {self._ready_fds[s.standby.pid]: s for s in self._services.values()
                       if s.standby is not None and s.standby.pid in self._ready_fds}
        ready, deadline = 0, time.monotonic() + timeout_s
        buffers = {fd: b"" for fd in waiting}
        while waiting and time.monotonic() < deadline:
            readable, _, _ = select.select(list(waiting), [], [], max(0.0, deadline - time.monotonic()))
            for fd in readable:
                chunk = os.read(fd, 64)
                buffers[fd] += chunk
                if b"ready" in buffers[fd] or not chunk:
                    svc = waiting.pop(fd)
                    if b"ready" in buffers[fd]:
                        ready += 1
                    else:
                        log.warning("%s: its standby (pid %d) ended before it was ready",
                                    svc.label, svc.standby.pid)
        for svc in waiting.values():
            log.warning("%s: its standby (pid %d) not ready after %.0f s", svc.label, svc.standby.pid,
                        timeout_s)
        return ready

    def _add(self, key: str, label: str, log_name: str, args: list[str], port: int) -> subprocess.Popen:
        if self._closed:
            raise RuntimeError("this LocalFarm is closed")
        with interrupts_deferred(), self._lock:
            proc = self._spawn(log_name, args)
            self._services[key] = _Service(key, label, args, port, proc)
        if self.policy is not None and self._supervisor is None:
            self._supervisor = threading.Thread(target=self._supervise, name="supervisor", daemon=True)
            self._supervisor.start()
        return proc

    def start_name_server(self, wait: bool = True, extra: Optional[list[str]] = None) -> subprocess.Popen:
        """The name server (``farm ns``); ``extra`` arguments go to it (e.g. ``--tls DIR``)."""
        args = ["ns", "--host", self.host, "--port", str(self.ns_port), *(extra or [])]
        proc = self._add("ns", "name server", "nameserver", args, self.ns_port)
        if wait and not wait_port(self.host, self.ns_port, self.start_timeout_s, proc=proc):
            raise NodeUnreachableError(f"name server did not come up on {self.host}:{self.ns_port}"
                                       f" within {self.start_timeout_s:.0f} s{self._see('nameserver')}")
        return proc

    def start_world(self, port: int, config: Optional[str] = None, extra: Optional[list[str]] = None,
                    wait: bool = True) -> subprocess.Popen:
        """The simulated world's real-time service (``farm world``)."""
        args = ["world", "--host", self.host, "--port", str(port), "--ns-host", self.host,
                "--ns-port", str(self.ns_port), *(["--config", str(config)] if config else []),
                *(extra or [])]
        proc = self._add("world", "world", "world", args, port)
        if wait and not wait_port(self.host, port, self.start_timeout_s, proc=proc):
            raise NodeUnreachableError(f"world service did not come up on {self.host}:{port} within"
                                       f" {self.start_timeout_s:.0f} s (exit code {proc.poll()})"
                                       f"{self._see('world')}")
        return proc

    def stop_name_server(self, sig: int = signal.SIGTERM) -> None:
        with self._lock:
            svc = self._services.get("ns")
            if svc is None or svc.expected_exit:
                return
            svc.expected_exit = True
        svc.proc.send_signal(sig)
        svc.proc.wait(10)

    def start_node(self, config: str, port: int, finger: Optional[str] = None,
                   overrides: Optional[dict] = None, wait: bool = True) -> subprocess.Popen:
        finger = finger or yaml.safe_load(Path(config).read_text())["finger"]
        args = ["sensor", "--config", str(config), "--host", self.host, "--port", str(port),
                "--ns-host", self.host, "--ns-port", str(self.ns_port)]
        for key, value in (overrides or {}).items():
            args += ["--set", f"{key}={yaml.safe_dump(value, default_flow_style=True).strip()}"]
        self.node_args[finger] = args
        proc = self._add(f"node:{finger}", f"node '{finger}'", f"sensor-{finger}", args, port)
        if wait and not wait_port(self.host, port, self.start_timeout_s, proc=proc):
            raise NodeUnreachableError(f"sensor '{finger}' did not come up on {self.host}:{port} within"
                                       f" {self.start_timeout_s:.0f} s (exit code {proc.poll()})"
                                       f"{self._see(f'sensor-{finger}')}")
        return proc

    def start_standbys(self) -> None:
        """With ``RestartPolicy.standby_nodes``: a loaded standby beside every node that has none,
        at a lower priority (call it once the nodes run: they load first)."""
        if self.policy is None or not self.policy.standby_nodes:
            raise RuntimeError("standby nodes need LocalFarm(supervise=RestartPolicy(standby_nodes=True))")
        with self._lock:
            for svc in self._services.values():
                if svc.key.startswith("node:") and svc.standby is None:
                    with interrupts_deferred():
                        svc.standby = self._spawn(_log_name(svc.key), svc.args, standby=True,
                                                  nice=standby_nice())

    def restart_node(self, finger: str, wait: bool = True) -> subprocess.Popen:
        """Start a (dead) node again by hand, on the same port."""
        with self._lock:
            svc = self._services[f"node:{finger}"]
            with interrupts_deferred():
                svc.proc = self._spawn(f"sensor-{finger}", svc.args)
            svc.expected_exit = False
        if wait and not wait_port(self.host, svc.port, self.start_timeout_s, proc=svc.proc):
            raise NodeUnreachableError(f"sensor '{finger}' did not come back on port {svc.port}"
                                       f"{self._see(f'sensor-{finger}')}")
        return svc.proc

    def kill_node(self, finger: str, sig: int = signal.SIGKILL) -> None:
        """Fault injection: a supervised farm brings the node back, an unsupervised one does not."""
        proc = self.nodes[finger]
        proc.send_signal(sig)
        proc.wait(10)

    # ---- supervision ----------------------------------------------------------------------
    def _supervise(self) -> None:
        while not self._halt.wait(self.policy.poll_s):
            with self._lock:
                for svc in list(self._services.values()):
                    self._check(svc, time.monotonic())

    def _check(self, svc: _Service, now_s: float) -> None:
        if svc.pending is not None and svc.proc.poll() is None and _listening(self.host, svc.port):
            svc.pending.up_at_s = time.monotonic()
            log.info("%s is back (pid %d, %.2f s after its death)", svc.label, svc.proc.pid,
                     svc.pending.restart_s)
            svc.pending = None
            if self.policy.standby_nodes and svc.key.startswith("node:") and svc.standby is None:
                # the next one loads at a lower priority, not to slow the nodes that run
                svc.standby = self._spawn(_log_name(svc.key), svc.args, standby=True, nice=standby_nice())
        if svc.restart_at_s is not None:
            if now_s >= svc.restart_at_s and not self._halt.is_set():
                svc.restart_at_s = None
                event = svc.history[-1]
                svc.proc = self._activate_standby(svc) or self._spawn(_log_name(svc.key), svc.args)
                event.restarted_at_s, event.new_pid = time.monotonic(), svc.proc.pid
                svc.pending = event
            return
        code = svc.proc.poll()
        if code is None or svc.expected_exit or self._halt.is_set():
            return
        svc.pending = None
        event = ServiceEvent(svc.label, svc.proc.pid, code, now_s)
        svc.history.append(event)
        self.events.append(event)
        if svc.restarts >= self.policy.max_restarts:
            svc.expected_exit = True
            log.error("%s (pid %d) died (%s) and its %d restarts are spent: it stays down",
                      svc.label, svc.proc.pid, _exit_text(code), self.policy.max_restarts)
            return
        svc.restarts += 1
        event.attempt = svc.restarts
        delay = self.policy.delay_s(svc.restarts)
        log.warning("%s (pid %d) died (%s); restart %d of %d%s", svc.label, svc.proc.pid, _exit_text(code),
                    svc.restarts, self.policy.max_restarts, f" in {delay:.1f} s" if delay else " now")
        svc.restart_at_s = now_s + delay
        self._check(svc, now_s)  # a restart due now starts at once

    def _activate_standby(self, svc: _Service) -> Optional[subprocess.Popen]:
        standby, svc.standby = svc.standby, None
        if standby is not None:
            self._forget_ready(standby)
        if standby is None or standby.poll() is not None:
            return None
        try:
            standby.stdin.write(b"go\n")
            standby.stdin.close()
        except OSError as exc:
            log.warning("%s: its standby (pid %d) did not take the go (%s); starting a new one",
                        svc.label, standby.pid, exc)
            _signal(standby, signal.SIGKILL)
            return None
        log.info("%s: its standby (pid %d) takes over", svc.label, standby.pid)
        return standby

    # ---- the end --------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the supervisor, then the nodes (so they can unregister), the world and the name
        server. Never raises: what cannot be stopped is logged."""
        self._closed = True
        self._halt.set()
        if self._supervisor is not None and self._supervisor is not threading.current_thread():
            self._supervisor.join(5)
        with self._lock:
            services = list(self._services.values())
        standbys = [s.standby for s in services if s.standby is not None]
        for p in standbys:
            try:
                p.stdin.close()  # EOF: a standby exits at once
            except OSError:
                pass
        groups = ([s for s in services if s.key.startswith("node:")],
                  [s for s in services if s.key == "world"], [s for s in services if s.key == "ns"])
        for i, group in enumerate(groups):
            procs = [s.proc for s in group] + (standbys if i == 0 else [])
            for p in procs:
                _signal(p, signal.SIGTERM)
            for p in procs:
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    _signal(p, signal.SIGKILL)
                    try:
                        p.wait(5)
                    except subprocess.TimeoutExpired:
                        log.error("process %d would not die", p.pid)
        for fd in self._ready_fds.values():
            os.close(fd)
        self._ready_fds.clear()
        for fh in self._logs:
            try:
                fh.close()
            except OSError as exc:
                log.error("closing a process log: %s", exc)

    def stop_all(self, grace_s: float = 1.5) -> None:
        """Ctrl-C: the supervisor stops, every child (standbys too) is told to stop at once, and
        what has not stopped within ``grace_s`` is killed; ``close()`` then only tidies up."""
        self._closed = True
        self._halt.set()
        with self._lock:
            services = list(self._services.values())
        procs = [s.proc for s in services] + [s.standby for s in services if s.standby is not None]
        deadline = time.monotonic() + grace_s
        for p in procs:
            _signal(p, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.info("pid %d did not stop within %.1f s: killed", p.pid, grace_s)
                _signal(p, signal.SIGKILL)
        for p in procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                log.error("process %d would not die", p.pid)

    def __enter__(self) -> LocalFarm:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _signal(proc: subprocess.Popen, sig: int) -> None:
    if proc.poll() is None:
        try:
            proc.send_signal(sig)
        except ProcessLookupError:
            pass


def _listening(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.05)
        return s.connect_ex((host, port)) == 0


def _exit_text(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def standby_nice() -> int:
    """The nice value a standby loads at: 10, not to slow the nodes that run, where a process may
    set itself back to 0 when it takes over (root, or RLIMIT_NICE allowing it); else 0, since a
    replacement that kept nice 10 would serve its finger at a lower priority for the rest of the run."""
    if os.name != "posix":
        return 0
    if os.geteuid() == 0:
        return 10
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_NICE)
    lowest = 20 - soft if soft != resource.RLIM_INFINITY else -20
    return 10 if lowest <= os.getpriority(os.PRIO_PROCESS, 0) else 0


def _log_name(key: str) -> str:
    if key == "ns":
        return "nameserver"
    return f"sensor-{key.split(':', 1)[1]}" if key.startswith("node:") else key
