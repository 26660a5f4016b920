"""A small typed client of `navmem serve`: sync (`Client`) and async (`AsyncClient`), HTTP and WebSocket.

    client = Client("http://127.0.0.1:8000", token=None)
    eid = client.open_episode(episode_id="ep1", goals=[{"instruction": "go to the sofa"}],
                              start_position=(0, 0, 0), camera={"width": 128, "height": 128})
    reply = client.step(eid, rgb)              # rgb: (H, W, 3) uint8; depth and pose for agents that map
    with client.stream(eid) as stream:         # the same steps over one WebSocket
        reply = stream.step(rgb)
    client.close_episode(eid)

HTTP rides on the standard library (one kept-alive connection per client); the WebSocket stream
needs the `websockets` package (`navmem[serve]`). Frames go raw by default (every bit kept, and
cheapest to encode); `encoding="png"` is lossless and smaller, "jpeg" lossy. A refusal is a
`RemoteError` carrying the server's status, field and line; a server that cannot be reached or
that drops the connection mid-step is a `ServerUnavailable`, one line naming the address.
"""

from __future__ import annotations

import asyncio
import base64
import http.client
import io
import json
import socket
import urllib.parse
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from navmem.errors import NavmemError


class RemoteError(NavmemError):
    """The server refused a request: `status`, `field` and its one-line message."""

    def __init__(self, status: int, field: str | None, message: str) -> None:
        super().__init__(f"server refused the request ({status}): {message}")
        self.status = int(status)
        self.field = field


class ServerUnavailable(NavmemError):
    """The server could not be reached, or went away while a request was in flight."""


def encode_image(array: np.ndarray, encoding: str = "raw") -> dict[str, Any]:
    """The JSON form of a picture (the server's `Image`): raw keeps every bit (uint8 or float32)."""
    array = np.ascontiguousarray(array)
    if encoding == "raw":
        if array.dtype not in (np.uint8, np.float32):
            raise NavmemError(f"raw pictures are uint8 or float32, got {array.dtype}")
        return {"encoding": "raw", "data": base64.b64encode(array.tobytes()).decode("ascii"),
                "shape": list(array.shape), "dtype": str(array.dtype)}  # fmt: skip
    if encoding not in ("png", "jpeg"):
        raise NavmemError(f"encoding must be raw, png or jpeg, got {encoding!r}")
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(array.astype(np.uint8)).save(buffer, format="PNG" if encoding == "png" else "JPEG", quality=95)
    return {"encoding": encoding, "data": base64.b64encode(buffer.getvalue()).decode("ascii")}


def step_message(rgb: np.ndarray, depth: np.ndarray | None = None, pose: tuple[Sequence[float], float] | None = None,
                 collided: bool = False, subgoal: int = 0, instruction: str = "",
                 goal_image: np.ndarray | None = None, encoding: str = "raw") -> dict[str, Any]:  # fmt: skip
    """A `StepIn` message: `pose` is (position (x, y, z), heading in radians)."""
    message: dict[str, Any] = {"rgb": encode_image(rgb, encoding), "collided": bool(collided),
                               "subgoal": int(subgoal), "instruction": instruction}  # fmt: skip
    if depth is not None:
        message["depth"] = encode_image(np.asarray(depth, dtype=np.float32), "raw")
    if pose is not None:
        message["pose"] = {"position": [float(v) for v in pose[0]], "heading": float(pose[1])}
    if goal_image is not None:
        message["goal_image"] = encode_image(goal_image, encoding)
    return message


def open_message(episode_id: str, goals: Sequence[Mapping[str, Any]], start_position: Sequence[float],
                 camera: Mapping[str, Any], instruction: str = "", kind: str = "moveto", seed: int = 0,
                 image_goal: np.ndarray | None = None) -> dict[str, Any]:  # fmt: skip
    """An `OpenEpisode` message (goals: instruction, radius, category each; no positions)."""
    message: dict[str, Any] = {"episode_id": episode_id, "instruction": instruction, "kind": kind,
                               "goals": [dict(g) for g in goals], "start_position": [float(v) for v in start_position],
                               "camera": dict(camera), "seed": int(seed)}  # fmt: skip
    if image_goal is not None:
        message["image_goal"] = encode_image(image_goal, "png")
    return message


class Client:
    """Synchronous client (module doc). Not for use from several threads at once."""

    def __init__(self, url: str, token: str | None = None, timeout: float = 120.0) -> None:
        """`url`: http://host:port of the server; `token`: its bearer token, if it asks for one."""
        parts = urllib.parse.urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise NavmemError(f"server url {url!r}: expected http://HOST:PORT")
        self.url = url.rstrip("/")
        self._parts = parts
        self.token = token
        self.timeout = float(timeout)
        self._conn: http.client.HTTPConnection | None = None

    # ---- episodes ------------------------------------------------------------------------------
    def agent(self) -> dict[str, Any]:
        """The served agent's spec (`GET /v1/agent`)."""
        return self.request("GET", "/v1/agent")

    def health(self) -> dict[str, Any]:
        """`GET /healthz`."""
        return self.request("GET", "/healthz")

    def open_episode(self, **fields: Any) -> str:
        """A new episode (fields of `open_message`); its id."""
        return str(self.request("POST", "/v1/episodes", open_message(**fields))["episode"])

    def reset_episode(self, eid: str, **fields: Any) -> None:
        """Start a new episode in episode `eid` (fields of `open_message`)."""
        self.request("POST", f"/v1/episodes/{eid}/reset", open_message(**fields))

    def step(self, eid: str, rgb: np.ndarray, **fields: Any) -> dict[str, Any]:
        """One step (fields of `step_message`): the `StepOut` reply (action, step, answer, target, stats)."""
        return self.request("POST", f"/v1/episodes/{eid}/step", step_message(rgb, **fields))

    def close_episode(self, eid: str) -> None:
        """End episode `eid`."""
        self.request("DELETE", f"/v1/episodes/{eid}")

    def stream(self, eid: str) -> Stream:
        """The WebSocket stream of episode `eid` (a context manager)."""
        return Stream(self, eid)

    # ---- transport -----------------------------------------------------------------------------
    def headers(self) -> dict[str, str]:
        """The headers of every request (the token, when there is one)."""
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def request(self, method: str, path: str, body: Any = None) -> dict[str, Any]:
        """One request; the JSON reply, RemoteError for a refusal, ServerUnavailable when no server answers."""
        payload = None if body is None else json.dumps(body, allow_nan=False).encode()
        headers = {**self.headers(), **({"Content-Type": "application/json"} if payload is not None else {})}
        for attempt in range(2):
            fresh = self._conn is None
            try:
                conn = self._connection()
                conn.request(method, path, body=payload, headers=headers)
                response = conn.getresponse()
                data = response.read()
                break
            except (ConnectionRefusedError, socket.gaierror) as exc:
                self.disconnect()
                raise ServerUnavailable(f"navmem server at {self.url} is unreachable ({exc.strerror or exc}); "
                                        "is `navmem serve` running?") from None  # fmt: skip
            except (http.client.HTTPException, OSError) as exc:
                self.disconnect()
                # a kept-alive connection the server had closed while idle: one retry on a new one
                if attempt == 0 and not fresh and isinstance(exc, (http.client.RemoteDisconnected, BrokenPipeError,
                                                                    ConnectionResetError)):  # fmt: skip
                    continue
                raise ServerUnavailable(f"navmem server at {self.url} went away during {method} {path} "
                                        f"({type(exc).__name__})") from None  # fmt: skip
        try:
            reply = json.loads(data) if data else {}
        except ValueError:
            raise ServerUnavailable(f"navmem server at {self.url}: {method} {path} answered {response.status} "
                                    "with a body that is not JSON") from None  # fmt: skip
        if response.status >= 400:
            raise RemoteError(response.status, reply.get("field"), str(reply.get("error", data[:200])))
        return reply

    def _connection(self) -> http.client.HTTPConnection:
        if self._conn is None:
            kind = http.client.HTTPSConnection if self._parts.scheme == "https" else http.client.HTTPConnection
            conn = kind(self._parts.hostname, self._parts.port, timeout=self.timeout)  # type: ignore[arg-type]
            conn.connect()
            # http.client writes a body over 2,000 bytes apart from its headers: without TCP_NODELAY,
            # Nagle's algorithm holds it until the server's delayed ACK, 40 ms a step
            conn.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._conn = conn
        return self._conn

    def disconnect(self) -> None:
        """Close the kept-alive connection (the next request opens another)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def ws_url(self, eid: str) -> str:
        """The WebSocket address of episode `eid`'s stream."""
        scheme = "wss" if self._parts.scheme == "https" else "ws"
        return f"{scheme}://{self._parts.netloc}/v1/episodes/{eid}/stream"


def _reply(text: Any, url: str) -> dict[str, Any]:
    reply = json.loads(text)
    if "error" in reply and "action" not in reply:
        raise RemoteError(int(reply.get("status", 400)), reply.get("field"), str(reply["error"]))
    return reply


class Stream:
    """One episode's steps over a WebSocket (synchronous); use as a context manager."""

    def __init__(self, client: Client, eid: str) -> None:
        """Connects on `__enter__`."""
        self.client, self.eid, self._ws, self._cm = client, eid, None, None

    def __enter__(self) -> Stream:
        from websockets.sync.client import connect

        try:
            self._cm = connect(self.client.ws_url(self.eid), additional_headers=self.client.headers(),
                               max_size=None, open_timeout=self.client.timeout)  # fmt: skip
            self._ws = self._cm.__enter__()
        except (OSError, Exception) as exc:
            raise ServerUnavailable(f"navmem server at {self.client.url}: stream of episode {self.eid} "
                                    f"could not open ({type(exc).__name__}: {exc})") from None  # fmt: skip
        return self

    def step(self, rgb: np.ndarray, **fields: Any) -> dict[str, Any]:
        """One step over the stream (fields of `step_message`)."""
        assert self._ws is not None, "use the stream as a context manager"
        try:
            self._ws.send(json.dumps(step_message(rgb, **fields), allow_nan=False))
            text = self._ws.recv(timeout=self.client.timeout)
        except Exception as exc:  # websockets' ConnectionClosed, TimeoutError, OSError
            raise ServerUnavailable(f"navmem server at {self.client.url}: stream of episode {self.eid} "
                                    f"ended ({type(exc).__name__})") from None  # fmt: skip
        return _reply(text, self.client.url)

    def __exit__(self, *exc: object) -> None:
        if self._ws is not None:
            self._cm.__exit__(None, None, None)
            self._ws = None


class AsyncClient:
    """The client for asyncio code: the same calls, awaited; steps over one WebSocket per episode.

    LiveEpisode control (open, reset, close) runs the synchronous client in a thread, one request at a
    time; `step` keeps one stream per episode open, so many episodes step concurrently.
    """

    def __init__(self, url: str, token: str | None = None, timeout: float = 120.0) -> None:
        """As `Client`."""
        self.sync = Client(url, token, timeout)
        self._lock = asyncio.Lock()
        self._streams: dict[str, Any] = {}

    async def _call(self, fn: Any, *args: Any, **kwargs: Any) -> Any:
        async with self._lock:
            return await asyncio.to_thread(fn, *args, **kwargs)

    async def agent(self) -> dict[str, Any]:
        """The served agent's spec."""
        return await self._call(self.sync.agent)

    async def open_episode(self, **fields: Any) -> str:
        """A new episode; its id."""
        return await self._call(self.sync.open_episode, **fields)

    async def reset_episode(self, eid: str, **fields: Any) -> None:
        """A new episode in episode `eid`."""
        await self._call(self.sync.reset_episode, eid, **fields)

    async def step(self, eid: str, rgb: np.ndarray, **fields: Any) -> dict[str, Any]:
        """One step of episode `eid` over its stream (opened on the first step)."""
        from websockets.asyncio.client import connect

        ws = self._streams.get(eid)
        try:
            if ws is None:
                ws = await connect(self.sync.ws_url(eid), additional_headers=self.sync.headers(),
                                   max_size=None).__aenter__()  # fmt: skip
                self._streams[eid] = ws
            await ws.send(json.dumps(step_message(rgb, **fields), allow_nan=False))
            text = await asyncio.wait_for(ws.recv(), self.sync.timeout)
        except Exception as exc:  # ConnectionClosed, OSError, TimeoutError
            self._streams.pop(eid, None)
            raise ServerUnavailable(f"navmem server at {self.sync.url}: stream of episode {eid} ended "
                                    f"({type(exc).__name__})") from None  # fmt: skip
        return _reply(text, self.sync.url)

    async def close_episode(self, eid: str) -> None:
        """End episode `eid` (and its stream)."""
        ws = self._streams.pop(eid, None)
        if ws is not None:
            await ws.close()
        await self._call(self.sync.close_episode, eid)

    async def aclose(self) -> None:
        """Close every stream and the HTTP connection."""
        for ws in list(self._streams.values()):
            await ws.close()
        self._streams.clear()
        self.sync.disconnect()
