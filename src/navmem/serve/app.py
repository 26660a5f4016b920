"""The HTTP and WebSocket face of `navmem serve` (FastAPI on uvicorn; pydantic models for every message).

    POST   /v1/episodes               OpenEpisode -> OpenedOut (201)
    POST   /v1/episodes/{id}/step     StepIn -> StepOut
    POST   /v1/episodes/{id}/reset    OpenEpisode -> OpenedOut (a new episode, same id)
    DELETE /v1/episodes/{id}
    WS     /v1/episodes/{id}/stream   StepIn text messages in, StepOut (or ErrorOut) messages out
    GET    /v1/agent                  AgentOut: the served spec, as `navmem eval` records it
    GET    /healthz, /metrics (Prometheus text), /openapi.json

Every refusal is a JSON `ErrorOut` with a 4xx status naming the field at fault. `Guard`, an ASGI
layer in front of the app, checks the bearer token (constant-time, `hmac.compare_digest`) on
every path but /healthz and /openapi.json, and bounds the request body before the app reads it:
a Content-Length over the bound is refused at once, a chunked body as soon as it passes it.
FastAPI is imported at the top (its route signatures are read from these names); only `navmem
serve` imports this module.
"""

from __future__ import annotations

import contextlib
import hmac
import json
import logging
import time
from collections.abc import AsyncIterator
from typing import Any

from fastapi import FastAPI, Request, WebSocket
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from starlette.exceptions import HTTPException

from navmem import __version__
from navmem.serve.protocol import (
    MAX_BODY_BYTES,
    AgentOut,
    ErrorOut,
    OpenEpisode,
    ServeError,
    OpenedOut,
    StepIn,
    StepOut,
    validation_error,
)
from navmem.serve.service import Service

OPEN_PATHS = frozenset({"/healthz", "/openapi.json"})
_LOG = logging.getLogger("navmem.serve")


def create_app(service: Service, token: str | None, max_body: int = MAX_BODY_BYTES) -> Any:
    """The ASGI application: the FastAPI app behind `Guard`."""
    @contextlib.asynccontextmanager
    async def lifespan(_: Any) -> AsyncIterator[None]:
        service.start()
        yield
        service.stop()  # after uvicorn has drained the requests in flight

    app = FastAPI(title="navmem serve", version=__version__, docs_url=None, redoc_url=None, lifespan=lifespan)
    errors = {"responses": {code: {"model": ErrorOut} for code in (400, 401, 404, 409, 410, 413, 422, 429)}}

    def refuse(exc: ServeError) -> JSONResponse:
        service.metrics.errors[exc.status] += 1
        return JSONResponse(exc.payload(), status_code=exc.status)

    @app.exception_handler(ServeError)
    async def _serve_error(_: Request, exc: ServeError) -> JSONResponse:
        return refuse(exc)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        return refuse(validation_error(exc))

    @app.exception_handler(HTTPException)
    async def _http(_: Request, exc: HTTPException) -> JSONResponse:
        return refuse(ServeError(exc.status_code, None, str(exc.detail)))

    @app.exception_handler(Exception)
    async def _bug(_: Request, exc: Exception) -> JSONResponse:
        _LOG.exception("navmem serve: internal error")
        service.metrics.errors[500] += 1
        return JSONResponse({"status": 500, "field": None, "error": f"internal error ({type(exc).__name__})"},
                            status_code=500)  # fmt: skip

    @app.get("/healthz")
    async def healthz() -> dict[str, Any]:
        return {"status": "ok", "agent": service.spec.name, "episodes": len(service.store)}

    @app.get("/metrics", response_class=PlainTextResponse)
    async def metrics() -> PlainTextResponse:
        return PlainTextResponse(service.render_metrics(), media_type="text/plain; version=0.0.4")

    @app.get("/v1/agent", response_model=AgentOut)
    async def agent() -> AgentOut:
        return service.info()

    @app.post("/v1/episodes", response_model=OpenedOut, status_code=201, **errors)
    async def open_episode(body: OpenEpisode) -> OpenedOut:
        return await service.open(body)

    @app.post("/v1/episodes/{eid}/step", response_model=StepOut, **errors)
    async def step(eid: str, body: StepIn) -> Response:
        start = time.perf_counter()
        out = await service.step(eid, body)
        service.metrics.latency.observe(time.perf_counter() - start)
        # serialised once, by pydantic's own encoder: FastAPI would validate the reply model again first
        return Response(out.model_dump_json(), media_type="application/json")

    @app.post("/v1/episodes/{eid}/reset", response_model=OpenedOut, **errors)
    async def reset(eid: str, body: OpenEpisode) -> OpenedOut:
        service.check_episode(eid)
        return await service.open(body, eid=eid)

    @app.delete("/v1/episodes/{eid}", **errors)
    async def close(eid: str) -> dict[str, Any]:
        service.close(eid)
        return {"episode": eid, "closed": True}

    @app.websocket("/v1/episodes/{eid}/stream")
    async def stream(websocket: WebSocket, eid: str) -> None:
        await _stream(service, websocket, eid, max_body)

    return Guard(app, token, max_body)


async def _stream(service: Service, websocket: Any, eid: str, max_body: int) -> None:
    """The WebSocket loop: a refused message is answered with its ErrorOut and the stream goes on;
    a binary or oversized message closes it (1003 / 1009), as does an unknown episode (1008)."""
    from pydantic import ValidationError
    from starlette.websockets import WebSocketDisconnect

    await websocket.accept()
    try:
        try:
            service.check_episode(eid)
        except ServeError as exc:
            await websocket.send_text(json.dumps(exc.payload()))
            await websocket.close(code=1008)
            return
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            text = message.get("text")
            if text is None:
                binary = ServeError(400, None, "binary message: send StepIn as JSON text")
                await _close(service, websocket, binary, 1003)
                return
            if len(text) > max_body:
                await _close(service, websocket, ServeError(413, None, f"message over {max_body} bytes"), 1009)
                return
            start = time.perf_counter()
            try:
                out = await service.step(eid, StepIn.model_validate_json(text))
            except ValidationError as exc:
                await _send_error(service, websocket, validation_error(exc, "message"))
                continue
            except ServeError as exc:
                await _send_error(service, websocket, exc)
                continue
            service.metrics.latency.observe(time.perf_counter() - start)
            await websocket.send_text(out.model_dump_json())
    except (WebSocketDisconnect, RuntimeError, OSError):
        return  # the client went away, possibly mid-step: its episode stays until closed or expired


async def _send_error(service: Service, websocket: Any, exc: ServeError) -> None:
    service.metrics.errors[exc.status] += 1
    await websocket.send_text(json.dumps(exc.payload()))


async def _close(service: Service, websocket: Any, exc: ServeError, code: int) -> None:
    await _send_error(service, websocket, exc)
    await websocket.close(code=code)


class Guard:
    """Token check and body bound in front of an ASGI app (module doc)."""

    def __init__(self, app: Any, token: str | None, max_body: int) -> None:
        """`token` None: no check (loopback only, `navmem.serve.server` sees to that)."""
        self.app = app
        self.token = None if token is None else token.encode()
        self.max_body = int(max_body)

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        """ASGI entry point."""
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        if self.token is not None and scope["path"] not in OPEN_PATHS and not self._authorized(scope):
            if kind == "websocket":
                await send({"type": "websocket.close", "code": 1008})  # before accept: the handshake gets 403
                return
            return await _json(send, ServeError(401, "authorization", "missing or wrong bearer token"))
        if kind == "websocket":
            return await self.app(scope, receive, send)
        length = _header(scope, b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_body):
            return await _json(send, ServeError(413, "body", f"request body over {self.max_body} bytes"))
        body = bytearray()
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            body += message.get("body", b"")
            if len(body) > self.max_body:
                return await _json(send, ServeError(413, "body", f"request body over {self.max_body} bytes"))
            if not message.get("more_body", False):
                break
        replayed = False

        async def replay() -> dict[str, Any]:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": bytes(body), "more_body": False}
            return await receive()

        return await self.app(scope, replay, send)

    def _authorized(self, scope: dict[str, Any]) -> bool:
        value = _header(scope, b"authorization") or ""
        scheme, _, given = value.partition(" ")
        assert self.token is not None
        # compared in constant time whatever the input; a wrong scheme still costs one comparison
        ok = hmac.compare_digest(given.strip().encode("utf-8", "replace"), self.token)
        return ok and scheme.lower() == "bearer"


def _header(scope: dict[str, Any], name: bytes) -> str | None:
    for key, value in scope.get("headers", ()):
        if key.lower() == name:
            return value.decode("latin-1")
    return None


async def _json(send: Any, exc: ServeError) -> None:
    body = json.dumps(exc.payload()).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    if exc.status == 401:
        headers.append((b"www-authenticate", b"Bearer"))
    await send({"type": "http.response.start", "status": exc.status, "headers": headers})
    await send({"type": "http.response.body", "body": body})
