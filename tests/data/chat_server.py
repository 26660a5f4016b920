"""A scripted OpenAI-compatible chat server on localhost for tests (stdlib `http.server` in a thread).

`ChatServer(script, default)` answers POST `/v1/chat/completions`. Each request takes the next item
of `script`; when the script is used up, `default` decides (a string, or a function of the request
body). An item is a reply string, `Fail(status)` (an HTTP error), or `Stall(seconds, then)` (sleep,
then answer `then`: a client with a shorter timeout gives up first). Every request body is kept in
`requests` (parsed JSON), in arrival order, so tests can check the prompts and images sent.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Union


@dataclass(frozen=True)
class Fail:
    """Answer with this HTTP status and an OpenAI-style error body."""

    status: int = 500


@dataclass(frozen=True)
class Stall:
    """Wait `seconds` before answering `then`."""

    seconds: float
    then: str = "move to the stalled reply"


Item = Union[str, Fail, Stall]
Default = Union[str, Callable[[dict], str]]


def completion(text: str, model: str) -> dict[str, Any]:
    """An OpenAI chat-completion response body carrying `text`."""
    return {
        "id": "chatcmpl-test",
        "object": "chat.completion",
        "created": 0,
        "model": model,
        "choices": [{"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": "stop"}],
        "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2},
    }


class ChatServer:
    """The server (see the module docstring); use as a context manager."""

    def __init__(self, script: list[Item] | None = None, default: Default = "move to the default reply") -> None:
        """Bind to a free port on 127.0.0.1 and start serving in a daemon thread."""
        self.script: list[Item] = list(script or [])
        self.default = default
        self.requests: list[dict] = []
        self.paths: list[str] = []
        self._lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:  # keep test output quiet
                pass

            def do_POST(self) -> None:  # noqa: N802 (http.server's name)
                length = int(self.headers.get("Content-Length", 0))
                body = json.loads(self.rfile.read(length) or b"{}")
                with server._lock:
                    server.requests.append(body)
                    server.paths.append(self.path)
                    item: Item = server.script.pop(0) if server.script else server._default(body)
                if isinstance(item, Stall):
                    time.sleep(item.seconds)
                    item = item.then
                if isinstance(item, Fail):
                    payload = json.dumps({"error": {"message": f"scripted failure {item.status}", "type": "test"}})
                    self._send(item.status, payload)
                    return
                self._send(200, json.dumps(completion(item, str(body.get("model", "")))))

            def _send(self, status: int, payload: str) -> None:
                data = payload.encode("utf-8")
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client timed out and left: expected for Stall items

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True)
        self._thread.start()

    def _default(self, body: dict) -> str:
        return self.default(body) if callable(self.default) else self.default

    @property
    def url(self) -> str:
        """The base URL a client takes (`http://127.0.0.1:PORT/v1`)."""
        return f"http://127.0.0.1:{self._httpd.server_address[1]}/v1"

    def close(self) -> None:
        """Stop serving and free the port."""
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5)

    def __enter__(self) -> ChatServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
