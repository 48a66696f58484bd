"""Who may talk to a node, the world and the name server, who may change their state, and the
limits every server process keeps.

- ``harden()``: process-wide Pyro5 limits set before a daemon listens: a message-size limit, an
  idle-connection timeout (an idle socket holds a server thread; the pool has 80) and no detailed
  tracebacks.
- ``enable_tls(tls_dir, name)``: mutual TLS with the farm's certificates (``farm certs``). Pyro5's
  TLS settings are process-wide: one process has one identity, which it shows as a server and as a
  client.
- ``GuardedDaemon``: a Pyro5 daemon that knows, per connection, whether the client is the
  controller (its certificate's common name on the rig; the run's control token in the connection
  handshake on loopback), and whose error replies carry a trimmed message and no traceback.
- ``controller_proxy(uri)``: a proxy that presents the control token.

Example (a node, by hand)::

    harden()
    daemon = GuardedDaemon(host="127.0.0.1", port=9101, control_token=control_token_from_env())
"""

from __future__ import annotations

import hmac
import logging
import os
import re
import socket
import ssl
from pathlib import Path
from typing import Optional

import Pyro5.api
import Pyro5.errors
import Pyro5.nameserver
import Pyro5.server
import Pyro5.socketutil
from Pyro5 import config

from microtac_farm.common.errors import AccessDeniedError, ConfigError, NodeUnreachableError
from microtac_farm.node import wire  # noqa: F401  (its clients get our errors typed)

log = logging.getLogger(__name__)

CONTROL_TOKEN_ENV = "MICROTAC_CONTROL_TOKEN"  # the run's control token, handed to its processes
TOKEN_KEY = "microtac_control_token"  # where a controller's handshake carries it
CONTROLLER_CN = "microtac.controller"  # the controller certificate's common name
MAX_MESSAGE_BYTES = 8 * 1024 * 1024  # a raw 1280x720 colour frame base64-encoded is 3.7 MB
HANDSHAKE_TIMEOUT_S = 3.0  # a new connection that has not shaken hands by then is closed
IDLE_TIMEOUT_S = 60.0  # a connection that has, and then sends nothing for this long, is closed
MAX_ERROR_CHARS = 300  # of an error message sent back to a client

_ABSOLUTE_DIRS = re.compile(r"(?<![\w.])/(?:[^/\s'\"]+/)+")


def harden() -> None:
    """The limits every server process of the farm keeps (call before creating its daemon).

    Pyro5's COMMTIMEOUT is every accepted socket's timeout: a socket that never completes the
    connection handshake holds its server thread for at most ``HANDSHAKE_TIMEOUT_S``. The farm's
    daemons lengthen it to ``IDLE_TIMEOUT_S`` once a client has shaken hands (``_IdleTimeout``)."""
    config.MAX_MESSAGE_SIZE = MAX_MESSAGE_BYTES
    config.COMMTIMEOUT = HANDSHAKE_TIMEOUT_S
    config.DETAILED_TRACEBACK = False


def control_token_from_env() -> Optional[str]:
    token = os.environ.get(CONTROL_TOKEN_ENV, "").strip()
    return token or None


# ---- TLS ------------------------------------------------------------------------------------------
class _LazyHandshakeContext(ssl.SSLContext):
    """A server context whose accepted sockets do their TLS handshake on first use, in the
    connection's own worker thread under the idle timeout, not inside ``accept()``: Pyro5's accept
    loop is one thread, and a client that connects and sends nothing would hold it for ever."""

    def wrap_socket(self, sock, server_side=False, do_handshake_on_connect=True, *args, **kwargs):
        if server_side:
            do_handshake_on_connect = False
        return super().wrap_socket(sock, server_side, do_handshake_on_connect, *args, **kwargs)


def tls_files(tls_dir: str | Path, name: str) -> tuple[Path, Path, Path]:
    """``(cert, key, ca)`` of ``name`` in a ``farm certs`` folder; ConfigError if one is missing."""
    d = Path(tls_dir)
    files = (d / f"{name}.crt", d / f"{name}.key", d / "ca.crt")
    for path in files:
        if not path.is_file():
            raise ConfigError(f"TLS: {path} is missing; make the farm's certificates with"
                              f" `farm certs {d}` and copy {name}.crt, {name}.key and ca.crt here")
    return files


def enable_tls(tls_dir: str | Path, name: str) -> None:
    """Mutual TLS for this whole process as ``name`` (``ns``, ``controller``, ``index``, ...).

    Servers ask every client for a certificate signed by the farm's CA; clients check the server's
    certificate and its address (the certificates' subject alternative names)."""
    cert, key, ca = (str(p) for p in tls_files(tls_dir, name))
    config.SSL = True
    config.SSL_REQUIRECLIENTCERT = True
    config.SSL_SERVERCERT, config.SSL_SERVERKEY = cert, key
    config.SSL_CLIENTCERT, config.SSL_CLIENTKEY = cert, key
    config.SSL_CACERTS = ca
    server = _LazyHandshakeContext(ssl.PROTOCOL_TLS_SERVER)
    server.minimum_version = ssl.TLSVersion.TLSv1_2
    try:
        server.load_cert_chain(cert, key)
        server.load_verify_locations(cafile=ca)
    except (ssl.SSLError, OSError) as exc:
        raise ConfigError(f"TLS: cannot load {cert} / {key} / {ca}: {exc}") from exc
    server.verify_mode = ssl.CERT_REQUIRED
    # Pyro5 builds its server context once and caches it in this module global: ours goes there
    setattr(Pyro5.socketutil, "__ssl_server_context", server)
    log.info("mutual TLS on as '%s' (CA %s)", name, ca)


def peer_common_name(conn) -> Optional[str]:
    """The common name of a TLS client's verified certificate, None on a plain connection."""
    sock = getattr(conn, "sock", None)
    getpeercert = getattr(sock, "getpeercert", None)
    if getpeercert is None:
        return None
    try:
        cert = getpeercert()
    except ValueError:  # handshake not done
        return None
    for rdn in (cert or {}).get("subject", ()):
        for key, value in rdn:
            if key == "commonName":
                return value
    return None


# ---- what crosses back to a client ---------------------------------------------------------------
def public_error(exc: BaseException) -> BaseException:
    """``exc`` as a client sees it: same type, message trimmed and without directories."""
    message = _ABSOLUTE_DIRS.sub("", str(exc))
    if len(message) > MAX_ERROR_CHARS:
        message = f"{message[:MAX_ERROR_CHARS]}... ({len(message)} characters)"
    try:
        out = type(exc)(message)
    except Exception:  # noqa: BLE001 - an exception type that takes other arguments
        out = Pyro5.errors.PyroError(f"{type(exc).__name__}: {message}")
    return out


class _PublicErrors:
    def _sendExceptionResponse(self, connection, seq, serializer_id, exc_value, tbinfo, flags=0,
                               annotations=None):
        log.debug("error reply: %s: %s", type(exc_value).__name__, exc_value)
        super()._sendExceptionResponse(connection, seq, serializer_id, public_error(exc_value), [],
                                       flags, annotations)


class _IdleTimeout:
    def validateHandshake(self, conn, data):
        response = super().validateHandshake(conn, data)
        sock = getattr(conn, "sock", None)
        if sock is not None:
            sock.settimeout(IDLE_TIMEOUT_S)
        return response


class GuardedDaemon(_PublicErrors, _IdleTimeout, Pyro5.server.Daemon):
    """A daemon that marks each connection as the controller's or a reader's at its handshake."""

    def __init__(self, *args, control_token: Optional[str] = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.control_token = control_token

    def validateHandshake(self, conn, data):
        role = "reader"
        if peer_common_name(conn) == CONTROLLER_CN:
            role = "controller"
        offered = data.get(TOKEN_KEY) if isinstance(data, dict) else None
        if offered is not None:
            if not (isinstance(offered, str) and self.control_token is not None
                    and hmac.compare_digest(offered.encode(), self.control_token.encode())):
                raise Pyro5.errors.SecurityError("control token refused")
            role = "controller"
        conn.microtac_role = role
        conn.microtac_knows_controller = self.control_token is not None or bool(config.SSL)
        return super().validateHandshake(conn, data)


class GuardedNameServerDaemon(_PublicErrors, _IdleTimeout, Pyro5.nameserver.NameServerDaemon):
    """The name server with the farm's error replies."""


def serve_name_server(host: str, port: int, broadcast: bool = False, loop_condition=lambda: True) -> None:
    """Run a name server (Pyro5's own) on ``host:port`` until ``loop_condition()`` is false."""
    try:
        daemon = GuardedNameServerDaemon(host, port)
    except OSError as exc:
        raise NodeUnreachableError(f"name server: cannot listen on {host}:{port} ({exc.strerror});"
                                   " is another name server running there?") from exc
    bcserver = None
    if broadcast and not host.startswith("127.") and daemon.sock.family == socket.AF_INET:
        bcserver = Pyro5.nameserver.BroadcastServer(daemon.uriFor(daemon.nameserver, nat=False))
        bcserver.runInThread()
    log.info("name server at %s (TLS %s)", daemon.locationStr, "on" if config.SSL else "off")
    try:
        daemon.requestLoop(loopCondition=loop_condition)
    finally:
        daemon.close()
        if bcserver is not None:
            bcserver.close()


def caller_role() -> str:
    """``controller`` or ``reader`` for a remote call; ``local`` for a call in this process."""
    conn = Pyro5.server.current_context.client
    if conn is None:
        return "local"
    return getattr(conn, "microtac_role", "reader")


def require_controller(what: str, who: str) -> None:
    """Refuse ``what`` unless the caller is the controller (or this process itself)."""
    role = caller_role()
    if role in ("controller", "local"):
        return
    if not getattr(Pyro5.server.current_context.client, "microtac_knows_controller", True):
        raise AccessDeniedError(
            f"{who}: {what} is the controller's alone, and {who} knows no controller: start it with"
            f" {CONTROL_TOKEN_ENV} set to the controller's token, or with TLS (`farm certs`)")
    raise AccessDeniedError(
        f"{who}: {what} is the controller's alone; this client is not the controller (the controller"
        f" shows the farm's '{CONTROLLER_CN}' certificate, or presents the run's control token,"
        f" {CONTROL_TOKEN_ENV})")


def controller_proxy(uri: str, token: Optional[str] = None, timeout_s: float = 1.0,
                     serializer: str = "msgpack") -> Pyro5.api.Proxy:
    """A proxy that connects as the controller: it presents ``token`` (default: the environment's
    ``MICROTAC_CONTROL_TOKEN``) in its handshake; on TLS the process's certificate speaks for it."""
    proxy = Pyro5.api.Proxy(uri)
    proxy._pyroTimeout = timeout_s
    proxy._pyroSerializer = serializer
    token = token if token is not None else control_token_from_env()
    if token:
        proxy._pyroHandshake = {TOKEN_KEY: token}
    return proxy
