"""Malformed and hostile requests: each is a 4xx JSON error naming the field (or a closed socket), and the
next well-formed request is served correctly.

One server (in this process, on loopback) with a token, a small body bound and four open episodes
at most. After every case a canary episode takes its next step, and its action must equal what an
in-process agent with the same seed does on the same frame: the server kept serving, and kept
every episode's memory its own.
"""

from __future__ import annotations

import base64
import http.client
import io
import json
import struct
import zlib

import numpy as np
import pytest
from serve_helpers import in_process, tiny_hiermem_checkpoint

pytest.importorskip("fastapi")

TOKEN = "t0ken-for-the-hostile-suite-0123"
SIZE = 32
MAX_BODY = 256 * 1024
CAMERA = {"width": SIZE, "height": SIZE}
OPEN = {"episode_id": "canary", "goals": [{"instruction": "go to the sofa"}, {"instruction": "then the bed"}],
        "start_position": [0.0, 0.0, 0.0], "camera": CAMERA, "seed": 9}


def _frame(k: int) -> np.ndarray:
    return np.random.default_rng(1000 + k).integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8)


def _raw(array: np.ndarray) -> dict:
    return {"encoding": "raw", "data": base64.b64encode(array.tobytes()).decode(), "shape": list(array.shape),
            "dtype": str(array.dtype)}


def _png_bytes(array: np.ndarray) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _bomb() -> bytes:
    """A PNG of a few hundred bytes whose header declares 50,000 x 50,000 RGB pixels."""
    header = struct.pack(">IIBBBBB", 50_000, 50_000, 8, 2, 0, 0, 0)
    body = zlib.compress(b"\0" * 4096, 9)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"IDAT", body) + _chunk(b"IEND", b"")


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


class Ctx:
    """The server's address and a raw HTTP requester."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.host, self.port = url.removeprefix("http://").split(":")

    def raw(self, method: str, path: str, body: bytes | None = None, token: str | None = TOKEN,
            headers: dict | None = None) -> tuple[int, dict]:  # fmt: skip
        conn = http.client.HTTPConnection(self.host, int(self.port), timeout=60)
        hdrs = {"Content-Type": "application/json", **({"Authorization": f"Bearer {token}"} if token else {}),
                **(headers or {})}  # fmt: skip
        conn.request(method, path, body=body, headers=hdrs)
        response = conn.getresponse()
        status, data = response.status, response.read()
        conn.close()
        return status, json.loads(data)

    def post(self, path: str, payload: object, **kw) -> tuple[int, dict]:
        return self.raw("POST", path, json.dumps(payload).encode(), **kw)

    def open(self, **changes) -> str:
        status, reply = self.post("/v1/episodes", {**OPEN, **changes})
        assert status == 201, reply
        return reply["episode"]

    def step(self, eid: str, **fields) -> tuple[int, dict]:
        return self.post(f"/v1/episodes/{eid}/step", {"rgb": _raw(_frame(0)), **fields})


def _open_with(**changes):
    return lambda c: c.post("/v1/episodes", {**OPEN, **changes})


def _open_without(key: str):
    return lambda c: c.post("/v1/episodes", {k: v for k, v in OPEN.items() if k != key})


def _step_with(**fields):
    return lambda c: c.step(c.open(), **fields)


def _rgb(image: dict):
    return lambda c: c.post(f"/v1/episodes/{c.open()}/step", {"rgb": image})


def _closed(c: Ctx) -> tuple[int, dict]:
    eid = c.open()
    assert c.raw("DELETE", f"/v1/episodes/{eid}")[0] == 200
    return c.step(eid)


def _nan_text(c: Ctx) -> tuple[int, dict]:
    text = json.dumps({**OPEN, "start_position": [0.0, 0.0, 0.0]}).replace("[0.0, 0.0, 0.0]", "[NaN, 0.0, 0.0]")
    return c.raw("POST", "/v1/episodes", text.encode())


def _chunked_over_bound(c: Ctx) -> tuple[int, dict]:
    conn = http.client.HTTPConnection(c.host, int(c.port), timeout=60)
    pieces = (b"x" * 65536 for _ in range(8))  # 512 KiB in chunks, no Content-Length
    conn.request("POST", f"/v1/episodes/{'0' * 32}/step", body=pieces, encode_chunked=True,
                 headers={"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"})
    response = conn.getresponse()
    out = response.status, json.loads(response.read())
    conn.close()
    return out


def _too_many(c: Ctx) -> tuple[int, dict]:
    opened = []
    try:
        for _ in range(8):
            status, reply = c.post("/v1/episodes", {**OPEN, "episode_id": "filler"})
            if status != 201:
                return status, reply
            opened.append(reply["episode"])
        raise AssertionError("no refusal after 8 episodes")
    finally:
        for eid in opened:
            c.raw("DELETE", f"/v1/episodes/{eid}")


def _expired(service):
    def case(c: Ctx) -> tuple[int, dict]:
        eid = c.open()
        real = service.store.clock
        service.store.clock = lambda: real() + 10_000.0  # every idle episode is now past its timeout
        try:
            return c.step(eid)
        finally:
            service.store.clock = real

    return case


PNG_OK = _png_bytes(_frame(0))
CASES = [
    # (id, request, expected status, field the error names (a prefix), or None)
    ("open-not-json", lambda c: c.raw("POST", "/v1/episodes", b"{not json"), 422, "body"),
    ("open-empty-body", lambda c: c.raw("POST", "/v1/episodes", b""), 422, "body"),
    ("open-a-list", lambda c: c.post("/v1/episodes", [1, 2, 3]), 422, "body"),
    ("open-missing-goals", _open_without("goals"), 422, "body.goals"),
    ("open-missing-camera", _open_without("camera"), 422, "body.camera"),
    ("open-no-goals", _open_with(goals=[]), 422, "body.goals"),
    ("open-extra-field", _open_with(pickle="gASV"), 422, "body.pickle"),
    ("open-width-as-text", _open_with(camera={"width": "32", "height": SIZE}), 422, "body.camera.width"),
    ("open-width-too-small", _open_with(camera={"width": 8, "height": SIZE}), 422, "body.camera.width"),
    ("open-width-huge", _open_with(camera={"width": 10**9, "height": SIZE}), 422, "body.camera.width"),
    ("open-fov-180", _open_with(camera={**CAMERA, "hfov_deg": 180.0}), 422, "body.camera.hfov_deg"),
    ("open-camera-extra", _open_with(camera={**CAMERA, "fisheye": True}), 422, "body.camera.fisheye"),
    ("open-start-two-values", _open_with(start_position=[0.0, 0.0]), 422, "body.start_position"),
    ("open-start-nan", _nan_text, 422, "body.start_position"),
    ("open-start-huge", _open_with(start_position=[1e300, 0.0, 0.0]), 422, "body.start_position"),
    ("open-negative-seed", _open_with(seed=-1), 422, "body.seed"),
    ("open-seed-as-float", _open_with(seed=1.5), 422, "body.seed"),
    ("open-long-episode-id", _open_with(episode_id="e" * 300), 422, "body.episode_id"),
    ("open-empty-episode-id", _open_with(episode_id=""), 422, "body.episode_id"),
    ("open-long-instruction", _open_with(instruction="go " * 2000), 422, "body.instruction"),
    ("open-too-many-goals", _open_with(goals=[{"instruction": "x"}] * 65), 422, "body.goals"),
    ("open-negative-radius", _open_with(goals=[{"instruction": "x", "radius": -1.0}]), 422, "body.goals"),
    ("open-image-goal-not-base64", _open_with(image_goal={"encoding": "png", "data": "!!!"}), 400, "image_goal"),
    ("step-unknown-episode", lambda c: c.step("0" * 32), 404, "episode"),
    ("step-closed-episode", _closed, 410, "episode"),
    ("step-missing-rgb", lambda c: c.post(f"/v1/episodes/{c.open()}/step", {"subgoal": 0}), 422, "body.rgb"),
    ("step-extra-field", _step_with(reward=1.0), 422, "body.reward"),
    ("step-encoding-bmp", _rgb({"encoding": "bmp", "data": ""}), 422, "body.rgb.encoding"),
    ("step-not-base64", _rgb({"encoding": "raw", "data": "%%%%", "shape": [SIZE, SIZE, 3]}), 400, "rgb.data"),
    ("step-raw-shape-mismatch", _rgb(_raw(np.zeros((16, 16, 3), np.uint8))), 422, "rgb.shape"),
    ("step-raw-without-shape", _rgb({"encoding": "raw", "data": _b64(bytes(SIZE * SIZE * 3))}), 422, "rgb.shape"),
    ("step-raw-truncated", _rgb({**_raw(_frame(0)), "data": _b64(_frame(0).tobytes()[:-7])}), 400, "rgb.data"),
    ("step-raw-float-frame", _rgb(_raw(np.zeros((SIZE, SIZE, 3), np.float32))), 422, "rgb.dtype"),
    ("step-png-truncated", _rgb({"encoding": "png", "data": _b64(PNG_OK[: len(PNG_OK) // 2])}), 400, "rgb.data"),
    ("step-png-wrong-size", _rgb({"encoding": "png", "data": _b64(_png_bytes(np.zeros((64, 64, 3), np.uint8)))}),
     422, "rgb.data"),
    ("step-png-bomb", _rgb({"encoding": "png", "data": _b64(_bomb())}), 422, "rgb.data"),
    ("step-png-bomb-as-image-goal", _open_with(image_goal={"encoding": "png", "data": _b64(_bomb())}), 422,
     "image_goal.data"),
    ("step-png-garbage", _rgb({"encoding": "png", "data": _b64(b"\x89PNG\r\n\x1a\n" + b"\x00" * 64)}), 400, "rgb.data"),
    ("step-jpeg-holding-png", _rgb({"encoding": "jpeg", "data": _b64(PNG_OK)}), 400, "rgb.data"),
    ("step-pose-nan", lambda c: c.raw("POST", f"/v1/episodes/{c.open()}/step", json.dumps(
        {"rgb": _raw(_frame(0)), "pose": {"position": [0, 0, 0], "heading": 0.5}}).replace("0.5", "NaN").encode()),
     422, "body.pose.heading"),
    ("step-pose-two-values", _step_with(pose={"position": [0.0, 0.0], "heading": 0.0}), 422, "body.pose.position"),
    ("step-subgoal-out-of-range", _step_with(subgoal=5), 422, None),
    ("step-subgoal-negative", _step_with(subgoal=-1), 422, "body.subgoal"),
    ("step-collided-as-text", _step_with(collided="yes"), 422, "body.collided"),
    ("step-depth-as-uint8", _step_with(depth=_raw(np.zeros((SIZE, SIZE), np.uint8))), 422, "depth.encoding"),
    ("step-depth-nan", _step_with(depth=_raw(np.full((SIZE, SIZE), np.nan, np.float32))), 422, "depth.data"),
    ("body-over-bound", lambda c: c.raw("POST", "/v1/episodes", b"x" * (MAX_BODY + 1)), 413, "body"),
    ("body-chunked-over-bound", _chunked_over_bound, 413, "body"),
    ("token-missing", lambda c: c.post("/v1/episodes", OPEN, token=None), 401, "authorization"),
    ("token-wrong", lambda c: c.post("/v1/episodes", OPEN, token=TOKEN[:-1] + "x"), 401, "authorization"),
    ("token-wrong-scheme", lambda c: c.post("/v1/episodes", OPEN, token=None,
                                            headers={"Authorization": f"Basic {TOKEN}"}), 401, "authorization"),
    ("token-on-metrics", lambda c: c.raw("GET", "/v1/agent", token="short"), 401, "authorization"),
    ("unknown-route", lambda c: c.raw("GET", "/v1/nothing"), 404, None),
    ("wrong-method", lambda c: c.raw("PUT", "/v1/episodes"), 405, None),
    ("too-many-episodes", _too_many, 429, None),
]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from navmem.agents.base import AgentSpec
    from navmem.agents.hiermem import build_hiermem_agent
    from navmem.serve.service import ServeLimits, Service

    checkpoint = str(tiny_hiermem_checkpoint(tmp_path_factory.mktemp("hostile") / "ckpt"))
    service = Service(AgentSpec("hiermem", checkpoint), ServeLimits(max_episodes=6, idle_timeout=600.0))
    with in_process(service, TOKEN, MAX_BODY) as url:
        ctx = Ctx(url)
        canary = {"eid": ctx.open(), "k": 0, "agent": build_hiermem_agent(None, 9, checkpoint, {})}
        from navmem.agents.base import GoalSpec
        from navmem.episode import Goal

        goals = tuple(Goal((0.0, 0.0, 0.0), 3.0, g["instruction"]) for g in OPEN["goals"])
        canary["agent"].reset(GoalSpec("canary", "", goals, (0.0, 0.0, 0.0)))
        yield ctx, service, canary


def _canary_step(ctx: Ctx, canary: dict, service=None) -> None:
    """The canary's next step equals the in-process agent's on the same frame (the case's episodes closed)."""
    from navmem.sim.base import AgentState, Observation

    if service is not None:
        for eid in service.store.ids():
            if eid != canary["eid"]:
                service.close(eid)

    k = canary["k"]
    status, reply = ctx.post(f"/v1/episodes/{canary['eid']}/step", {"rgb": _raw(_frame(k))})
    assert status == 200, reply
    blank = np.zeros((SIZE, SIZE), np.float32)
    obs = Observation(_frame(k), blank, blank.astype(np.int32), AgentState((0.0, 0.0, 0.0), 0.0))
    assert reply["step"] == k and reply["action"] == int(canary["agent"].act(obs))
    canary["k"] += 1


def test_the_suite_is_large_enough() -> None:
    assert len(CASES) + len(WS_CASES) + 1 >= 40


@pytest.mark.parametrize("request_, status, field", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_a_bad_request_is_one_4xx_json_error_and_the_server_serves_on(server, request_, status, field) -> None:
    ctx, service, canary = server
    got, reply = request_(ctx)
    assert got == status, reply
    assert set(reply) == {"status", "field", "error"} and reply["status"] == status
    assert isinstance(reply["error"], str) and reply["error"] and "\n" not in reply["error"]
    if field is not None:
        assert reply["field"] is not None and reply["field"].startswith(field), reply
    _canary_step(ctx, canary, service)


def test_an_expired_episode_is_told_so_and_the_rest_go_on(server) -> None:
    ctx, service, canary = server
    status, reply = _expired(service)(ctx)
    assert status == 410 and "expired" in reply["error"], reply
    canary["eid"] = ctx.open()  # the canary expired with it: a new one, and a new reference agent
    from navmem.agents.base import GoalSpec
    from navmem.episode import Goal

    canary["agent"].reset(GoalSpec("canary", "", tuple(Goal((0.0, 0.0, 0.0), 3.0, g["instruction"])
                                                        for g in OPEN["goals"]), (0.0, 0.0, 0.0)))  # fmt: skip
    canary["k"] = 0
    _canary_step(ctx, canary)


def _ws(ctx: Ctx, eid: str, token: str | None = TOKEN):
    from websockets.sync.client import connect

    url = ctx.url.replace("http://", "ws://") + f"/v1/episodes/{eid}/stream"
    return connect(url, additional_headers={"Authorization": f"Bearer {token}"} if token else {}, max_size=None)


def _ws_no_token(ctx: Ctx) -> None:
    from websockets.exceptions import InvalidStatus

    with pytest.raises(InvalidStatus):
        with _ws(ctx, ctx.open(), token=None):
            pass


def _ws_unknown(ctx: Ctx) -> None:
    from websockets.exceptions import ConnectionClosed

    with _ws(ctx, "0" * 32) as ws:
        assert json.loads(ws.recv())["status"] == 404
        with pytest.raises(ConnectionClosed):
            ws.recv()
        assert ws.close_code == 1008


def _ws_garbage_text_then_a_good_step(ctx: Ctx) -> None:
    with _ws(ctx, ctx.open()) as ws:
        for junk in ("not json at all", "[]", json.dumps({"rgb": "nope"}), json.dumps({"rgb": _raw(_frame(0)), "x": 1})):
            ws.send(junk)
            reply = json.loads(ws.recv())
            assert reply["status"] == 422 and reply["field"].startswith("message"), reply
        ws.send(json.dumps({"rgb": _raw(_frame(0))}))
        assert json.loads(ws.recv())["step"] == 0


def _ws_binary(ctx: Ctx) -> None:
    from websockets.exceptions import ConnectionClosed

    with _ws(ctx, ctx.open()) as ws:
        ws.send(b"\x80\x04\x95 pickled bytes")
        assert json.loads(ws.recv())["status"] == 400
        with pytest.raises(ConnectionClosed):
            ws.recv()
        assert ws.close_code == 1003


def _ws_oversized(ctx: Ctx) -> None:
    from websockets.exceptions import ConnectionClosed

    with _ws(ctx, ctx.open()) as ws:
        ws.send("x" * (MAX_BODY + 10))
        assert json.loads(ws.recv())["status"] == 413
        with pytest.raises(ConnectionClosed):
            ws.recv()


def _ws_vanishes_mid_step(ctx: Ctx) -> None:
    eid = ctx.open()
    ws = _ws(ctx, eid).__enter__()
    ws.send(json.dumps({"rgb": _raw(_frame(0))}))
    ws.socket.close()  # gone without a close frame, the step in flight
    # the episode is released once its step is done: the next step over HTTP is its second
    for _ in range(200):
        status, reply = ctx.step(eid)
        if status != 409:
            break
    assert status == 200 and reply["step"] == 1, reply


WS_CASES = [("ws-no-token", _ws_no_token), ("ws-unknown-episode", _ws_unknown),
            ("ws-garbage-text", _ws_garbage_text_then_a_good_step), ("ws-binary", _ws_binary),
            ("ws-oversized", _ws_oversized), ("ws-vanishes-mid-step", _ws_vanishes_mid_step)]


@pytest.mark.parametrize("case", [c[1] for c in WS_CASES], ids=[c[0] for c in WS_CASES])
def test_a_bad_stream_is_answered_or_closed_and_the_server_serves_on(server, case) -> None:
    ctx, service, canary = server
    case(ctx)
    _canary_step(ctx, canary, service)


def test_health_needs_no_token_and_metrics_count_the_refusals(server) -> None:
    ctx, _, _ = server
    conn = http.client.HTTPConnection(ctx.host, int(ctx.port), timeout=30)
    conn.request("GET", "/healthz")
    assert json.loads(conn.getresponse().read())["status"] == "ok"
    conn.request("GET", "/metrics", headers={"Authorization": f"Bearer {TOKEN}"})
    text = conn.getresponse().read().decode()
    conn.close()
    counts = {line.split()[0]: float(line.split()[1]) for line in text.splitlines() if not line.startswith("#")}
    assert counts['navmem_errors_total{status="422"}'] >= 20 and counts["navmem_steps_total"] >= 1
    assert counts['navmem_step_seconds_bucket{le="+Inf"}'] == counts["navmem_step_seconds_count"]


def test_png_and_jpeg_frames_are_served_and_the_schema_is_published(server) -> None:
    ctx, service, canary = server
    eid = ctx.open()
    png = {"encoding": "png", "data": _b64(_png_bytes(_frame(3)))}
    from navmem.client import encode_image

    jpeg = encode_image(_frame(3), "jpeg")
    for k, image in enumerate((png, jpeg, _raw(_frame(3)))):
        status, reply = ctx.post(f"/v1/episodes/{eid}/step", {"rgb": image})
        assert status == 200 and reply["step"] == k and reply["action_name"] in ("stop", "move_forward", "turn_left",
                                                                                 "turn_right")  # fmt: skip
    service.close(eid)
    conn = http.client.HTTPConnection(ctx.host, int(ctx.port), timeout=30)
    conn.request("GET", "/openapi.json")  # published without a token, as /healthz
    schema = json.loads(conn.getresponse().read())
    conn.close()
    assert {"/v1/episodes", "/v1/episodes/{eid}/step", "/v1/agent", "/metrics"} <= set(schema["paths"])
    assert {"StepIn", "StepOut", "OpenEpisode", "ErrorOut"} <= set(schema["components"]["schemas"])
    _canary_step(ctx, canary, service)
