"""Run the app on uvicorn: bind first (so `--port 0` can say which port it got), then serve on that socket.

`serve()` is what `gcs-planner serve` calls (blocks until SIGINT/SIGTERM); `ServerThread` runs the same server
on a thread of this process, for tests and the load test's in-process mode.
"""

from __future__ import annotations

import ipaddress
import socket
import threading
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from gcs_planner.errors import OutputError, ScenarioError
from gcs_planner.server.app import MIN_TOKEN_CHARS, ServerConfig, create_app

GRACEFUL_SHUTDOWN_S = 3.0  # open event streams are cut after this on shutdown


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 or 'localhost'."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def read_token(path: str | Path) -> str:
    """The token in a file (surrounding whitespace stripped); ScenarioError when unreadable or too short."""
    try:
        token = Path(path).read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"--token-file {path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    if len(token) < MIN_TOKEN_CHARS or any(c.isspace() for c in token):
        raise ScenarioError(f"--token-file {path}: the token must be one word of at least {MIN_TOKEN_CHARS} "
                            f"characters (e.g. python -c 'import secrets; print(secrets.token_urlsafe(32))')")
    return token


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on host:port (0: any free port); OutputError when the address cannot be bound."""
    if not 0 <= port <= 65535:
        raise ScenarioError(f"--port {port} is out of range 0-65535")
    try:
        infos = socket.getaddrinfo(host.strip("[]"), port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise ScenarioError(f"--host {host!r}: {exc.strerror}") from None
    family, _, proto, _, address = infos[0]
    # proto IPPROTO_TCP, not 0: asyncio sets TCP_NODELAY only on such sockets, and without it a response's body
    # waits ~40 ms for the ACK of its head on a keep-alive connection (Nagle against delayed ACK)
    sock = socket.socket(family, socket.SOCK_STREAM, proto or socket.IPPROTO_TCP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.bind(address)
        sock.listen(128)
    except OSError as exc:
        sock.close()
        raise OutputError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    sock.set_inheritable(True)
    return sock


def _server(config: ServerConfig, access_log: bool) -> object:
    import uvicorn

    uv = uvicorn.Config(create_app(config), log_level="warning", access_log=access_log, lifespan="on",
                        timeout_graceful_shutdown=int(GRACEFUL_SHUTDOWN_S), server_header=False)
    return uvicorn.Server(uv)


def serve(config: ServerConfig, host: str, port: int, *, access_log: bool = False,
          on_ready: Callable[[str], None] | None = None) -> None:
    """Bind, report the URL through on_ready, serve until interrupted. ScenarioError when off loopback without a
    token (nothing is bound)."""
    loopback = is_loopback(host)
    if not loopback and config.token is None:
        raise ScenarioError(f"--host {host} is not a loopback address: serving there needs --token-file (every "
                            f"request must then carry the token)")
    config = replace(config, loopback_only=loopback)
    sock = bind(host, port)
    server = _server(config, access_log)
    if on_ready is not None:
        on_ready(url_of(sock))
    try:
        server.run(sockets=[sock])  # type: ignore[attr-defined]
    finally:
        sock.close()


def url_of(sock: socket.socket) -> str:
    addr = sock.getsockname()
    host = f"[{addr[0]}]" if sock.family == socket.AF_INET6 else addr[0]
    return f"http://{host}:{addr[1]}"


class ServerThread:
    """The service on 127.0.0.1:<free port> in a thread of this process: `with ServerThread(cfg) as url: ...`.

    It binds loopback only; a config with loopback_only=False (a token, no Host check) behaves as the service
    does off loopback, for tests."""

    def __init__(self, config: ServerConfig, host: str = "127.0.0.1", port: int = 0) -> None:
        if not is_loopback(host):
            raise ScenarioError("ServerThread serves on loopback only")
        self.config = config
        self._sock = bind(host, port)
        self.url = url_of(self._sock)
        self._server = _server(self.config, False)
        self._thread = threading.Thread(target=self._run, name="gcs-serve", daemon=True)
        self._error: BaseException | None = None

    def _run(self) -> None:
        try:
            self._server.run(sockets=[self._sock])  # type: ignore[attr-defined]
        except BaseException as exc:  # reported by start()/stop()
            self._error = exc

    def start(self, timeout_s: float = 30.0) -> str:
        self._thread.start()
        import time

        deadline = time.monotonic() + timeout_s
        while not getattr(self._server, "started", False):
            if self._error is not None or not self._thread.is_alive():
                raise RuntimeError(f"the server did not start: {self._error!r}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the server did not start within {timeout_s:g} s")
            time.sleep(0.02)
        return self.url

    def stop(self, timeout_s: float = 30.0) -> None:
        self._server.should_exit = True  # type: ignore[attr-defined]
        self._thread.join(timeout_s)
        self._sock.close()

    def __enter__(self) -> str:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
