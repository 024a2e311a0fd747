"""Running the console: uvicorn on a socket bound beforehand (so port 0 works and is known).

:func:`serve_console` runs in the calling thread until interrupted (the
``serve`` command); :class:`ConsoleServer` runs in a background thread (tests,
benchmarks) and stops cleanly.
"""

from __future__ import annotations

import ipaddress
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import uvicorn

from loopdoctor.errors import UsageError
from loopdoctor.loopfile import LoopFile
from loopdoctor.web.app import create_app
from loopdoctor.web.console import Console
from loopdoctor.web.hub import Hub
from loopdoctor.web.tokens import Tokens

__all__ = ["ConsoleServer", "Exposure", "bind", "is_loopback", "make_console", "serve_console"]


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on host:port (port 0: a free one).

    Raises
    ------
    UsageError
        The address cannot be bound (in use, not ours, bad name).
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise UsageError(f"--host {host!r}: not an address of this machine ({exc})") from None
    family, _, _, _, addr = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(addr)
    except OSError as exc:
        sock.close()
        raise UsageError(
            f"--host {host} --port {port}: cannot listen there ({exc.strerror})"
        ) from None
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def make_console(
    loop: LoopFile,
    db: Path,
    *,
    speed: float = 1.0,
    supervise: bool = True,
    hold: bool = True,
    argv: list[str] | None = None,
    hub: Hub | None = None,
) -> Console:
    """A console with a fresh hub."""
    return Console(loop, db, hub or Hub(), speed=speed, supervise=supervise, hold=hold, argv=argv)


@dataclass(frozen=True, slots=True)
class Exposure:
    """How a console is reached: TLS files, and the host names it answers to.

    Attributes
    ----------
    tls_cert, tls_key
        PEM certificate and key: the console speaks HTTPS (and WSS). A bind
        beyond loopback needs them, unless plain HTTP was asked for explicitly.
    allowed_hosts
        Host names (Host header) a non-loopback console answers besides the
        loopback names; others get 400 (DNS rebinding).
    """

    tls_cert: Path | None = None
    tls_key: Path | None = None
    allowed_hosts: tuple[str, ...] = ()


def _config(
    console: Console, tokens: Tokens, loopback: bool, exposure: Exposure | None = None
) -> uvicorn.Config:
    exp = exposure or Exposure()
    app = create_app(console, tokens, loopback_only=loopback, allowed_hosts=exp.allowed_hosts)
    return uvicorn.Config(
        app,
        ssl_certfile=None if exp.tls_cert is None else str(exp.tls_cert),
        ssl_keyfile=None if exp.tls_key is None else str(exp.tls_key),
        log_level="warning",
        access_log=False,
        ws="websockets-sansio",
        lifespan="on",
        ws_ping_interval=20.0,
        ws_ping_timeout=20.0,
        timeout_graceful_shutdown=3,
    )


def serve_console(
    console: Console, tokens: Tokens, sock: socket.socket, exposure: Exposure | None = None
) -> None:
    """Serve until interrupted (Ctrl-C): the running session is stopped and recorded."""
    host = sock.getsockname()[0]
    server = uvicorn.Server(_config(console, tokens, is_loopback(str(host)), exposure))
    server.run(sockets=[sock])


class ConsoleServer:
    """The console served from a background thread on a free loopback port.

    Examples
    --------
    ::

        srv = ConsoleServer(console, tokens).start()
        ...  # srv.url
        srv.stop()
    """

    def __init__(
        self,
        console: Console,
        tokens: Tokens,
        host: str = "127.0.0.1",
        exposure: Exposure | None = None,
    ) -> None:
        self.console = console
        self.tokens = tokens
        self.sock = bind(host, 0)
        port = self.sock.getsockname()[1]
        tls = exposure is not None and exposure.tls_cert is not None
        self.url = f"{'https' if tls else 'http'}://{host}:{port}"
        self.ws_url = f"{'wss' if tls else 'ws'}://{host}:{port}/ws"
        self.server = uvicorn.Server(_config(console, tokens, is_loopback(host), exposure))
        self.thread = threading.Thread(target=self._serve, name="loopdoctor-web", daemon=True)
        self.error: BaseException | None = None

    def _serve(self) -> None:
        try:
            self.server.run(sockets=[self.sock])
        except BaseException as exc:  # reported by start()/stop()
            self.error = exc

    def start(self, timeout: float = 20.0) -> ConsoleServer:
        self.thread.start()
        deadline = time.monotonic() + timeout
        while not self.server.started:
            if self.error is not None or not self.thread.is_alive():
                raise RuntimeError(f"the console server did not start: {self.error!r}")
            if time.monotonic() > deadline:
                raise RuntimeError("the console server did not start in time")
            time.sleep(0.01)
        return self

    def stop(self, timeout: float = 20.0) -> None:
        self.server.should_exit = True
        self.thread.join(timeout)
        self.sock.close()

    def __enter__(self) -> ConsoleServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
