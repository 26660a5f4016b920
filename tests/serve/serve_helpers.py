"""Shared pieces of the serve tests: tiny checkpoints and episodes, and `navmem serve` as a real process."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

SERVE = [sys.executable, "-c", "import sys; from navmem.cli.main import main; sys.exit(main())"]
_READY = re.compile(r"serving on (http://\S+) ")


def tiny_hiermem_checkpoint(path: Path, seed: int = 3) -> Path:
    """The tiny random hiermem policy (32 px) saved as a checkpoint."""
    from navmem.agents.hiermem import build_hiermem_agent
    from navmem.policies.hiermem.checkpoint import save_checkpoint

    save_checkpoint(build_hiermem_agent(None, seed, None, {}).policy, path)
    return path


def tiny_vlm_checkpoint(path: Path, seed: int = 7) -> Path:
    """The tiny random compressed-memory navigator saved as a checkpoint."""
    from navmem.policies.astra.tiny import tiny_navigator
    from navmem.policies.factory import save_checkpoint

    save_checkpoint(tiny_navigator(rate=4, seed=seed), path)
    return path


def episodes_file(out: Path, task: str, per_house: int) -> Path:
    """`navmem episodes` on the val_unseen house 4 (32 px frames)."""
    from navmem.cli.main import main

    assert main(["episodes", "--task", task, "--houses", "4:5", "--per-house", str(per_house), "--split",
                 "val_unseen", "--size", "32", "--out", str(out)]) == 0
    return out / "episodes.json.gz"


class Server:
    """A running `navmem serve` process: its url, its stderr so far, and how to end it."""

    def __init__(self, proc: subprocess.Popen, url: str, lines: list[str]) -> None:
        self.proc, self.url, self.lines = proc, url, lines

    @property
    def port(self) -> int:
        return int(self.url.rsplit(":", 1)[1])

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 60.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout=timeout)


def start_server(*args: str, timeout: float = 120.0) -> Server:
    """`navmem serve ARGS --port 0` (unless a port is given), once it listens."""
    argv = [*SERVE, "serve", *args]
    if "--port" not in args:
        argv += ["--port", "0"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    proc = subprocess.Popen(argv, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env)
    lines: list[str] = []
    found: list[str] = []

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)
            match = _READY.search(line)
            if match and not found:
                found.append(match.group(1))

    threading.Thread(target=read, daemon=True).start()
    deadline = time.monotonic() + timeout
    while not found:
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError("navmem serve did not start: " + "".join(lines)[-2000:])
        time.sleep(0.05)
    return Server(proc, found[0], lines)


@contextlib.contextmanager
def serving(*args: str) -> Iterator[Server]:
    """A server for the duration of a `with` block (SIGTERM at its end, killed if that fails)."""
    server = start_server(*args)
    try:
        yield server
    finally:
        try:
            server.stop()
        except subprocess.TimeoutExpired:
            server.proc.kill()
            server.proc.wait()


@contextlib.contextmanager
def in_process(service, token: str | None = None, max_body: int | None = None) -> Iterator[str]:
    """The app of `service` on uvicorn in a thread of this process (loopback, a free port); yields its url."""
    import socket

    import uvicorn

    from navmem.serve.app import create_app

    app = create_app(service, token, **({} if max_body is None else {"max_body": max_body}))
    config = uvicorn.Config(app, host="127.0.0.1", port=0, log_level="critical", lifespan="on")
    server = uvicorn.Server(config)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM, socket.IPPROTO_TCP)  # asyncio's TCP_NODELAY
    sock.bind(("127.0.0.1", 0))
    sock.listen(128)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "the in-process server did not start"
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{sock.getsockname()[1]}"
    finally:
        server.should_exit = True
        thread.join(timeout=30)
        sock.close()
