"""Run the server: the address rule, the token file, uvicorn, and how the process ends.

Safe by default: it binds loopback unless told otherwise, and a non-loopback address without a
token is refused (NavmemError: one line, exit 2 from the CLI). SIGTERM stops accepting
connections, lets the steps in flight finish and be answered, stops the model thread and returns
normally (exit 0); uvicorn on its own re-raises the signal after draining, which would end the
process by the signal instead. Ctrl-C ends as every verb's does (exit 130).
"""

from __future__ import annotations

import ipaddress
import signal
import socket
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError
from navmem.serve.protocol import MAX_BODY_BYTES

MIN_TOKEN = 16  # characters: a token guessable in a few tries protects nothing


def is_loopback(host: str) -> bool:
    """Whether `host` names only this machine (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def read_token(path: str | None) -> str | None:
    """The token of `--token-file` (its first line, stripped); None without one."""
    if path is None:
        return None
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise NavmemError(f"--token-file {path}: unreadable ({getattr(exc, 'strerror', None) or exc})") from None
    token = text.strip().splitlines()[0].strip() if text.strip() else ""
    if len(token) < MIN_TOKEN or any(c.isspace() or not c.isprintable() for c in token):
        raise NavmemError(f"--token-file {path}: the token must be one line of at least {MIN_TOKEN} printable "
                          "characters without spaces")  # fmt: skip
    return token


def check_address(host: str, port: int, token: str | None) -> None:
    """Refuse a non-loopback host without a token, and a port out of range."""
    if not 0 <= port <= 65535:
        raise NavmemError(f"--port must lie in 0..65535, got {port}")
    if not is_loopback(host) and token is None:
        raise NavmemError(f"--host {host} is not a loopback address: serving beyond this machine needs "
                          "--token-file (a bearer token every request must carry)")  # fmt: skip


def serve_forever(app: Any, host: str, port: int, log: Any = None) -> None:
    """Serve `app` until SIGTERM (drained, then returns) or Ctrl-C (KeyboardInterrupt)."""
    import uvicorn

    class _Server(uvicorn.Server):
        def handle_exit(self, sig: int, frame: Any) -> None:
            if sig == signal.SIGTERM:
                self.should_exit = True  # drain and return, without re-raising SIGTERM afterwards
                return
            super().handle_exit(sig, frame)

    config = uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False, lifespan="on",
                            ws_max_size=MAX_BODY_BYTES, timeout_graceful_shutdown=30, server_header=False)  # fmt: skip
    server = _Server(config)
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # IPPROTO_TCP named, not 0: asyncio sets TCP_NODELAY only on sockets whose proto says TCP, and
    # without it each kept-alive reply waits 40 ms for the client's delayed ACK (Nagle)
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host.strip("[]"), port))
        sock.listen(2048)  # listening before the line below, so a client told the port is never refused
    except OSError as exc:
        sock.close()
        raise NavmemError(f"--host {host} --port {port}: cannot listen ({exc.strerror})") from None
    if log is not None:
        bound = sock.getsockname()[1]
        log(f"serving on http://{host}:{bound} (SIGTERM drains and exits)")
    server.run(sockets=[sock])  # a Ctrl-C is re-raised by uvicorn after it: KeyboardInterrupt, exit 130
