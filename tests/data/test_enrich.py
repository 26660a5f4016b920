"""Stage 2 enrichment: every ground-truth sentence re-checked claim by claim; the chat enricher and client.

The ground-truth check does not trust the enricher's claim list: it parses each sentence, re-derives
every colour, material, size and relation from the house and the semantic/RGB first frame with its
own geometry, and then also requires the claim list to say exactly what the sentence says.
"""

from __future__ import annotations

import base64
import io
import math
import re

import numpy as np
import pytest
from chat_server import ChatServer, Fail, Stall
from data_helpers import start_views
from PIL import Image

from navmem.data.chat import ChatClient, ChatError, ChatSettings, backoff_delays
from navmem.data.pipelines.enrich import (
    SYSTEM_PROMPT,
    ChatEnricher,
    Enrichment,
    GroundTruthEnricher,
    Rejection,
    View,
    rule_violation,
)
from navmem.scene.categories import CATEGORIES, COLORS, MATERIALS
from navmem.sim.base import AgentState, forward_vector

SIZE = 64
UNCERTAIN = ("maybe", "probably", "around", "approximately", "seems", "perhaps", "possibly", "likely", "might")
REL = {
    "to the left of the": "left_of", "to the right of the": "right_of", "in front of the": "in_front_of",
    "behind the": "behind", "next to the": "next_to", "on the": "on", "in the": "in_room",
}


def make_views(house_seeds: list[int], per_house: int, size: int = SIZE) -> list[View]:
    """Stage-1 episodes (single segment) as views of their first frames, many starts per house."""
    return start_views(house_seeds, per_house, 11, size)


# ----------------------------------------------------------------------------------- independent geometry
def _cam(state: AgentState, p) -> tuple[float, float]:
    """(right, ahead) of a world point, from sim.base's forward vector (right = forward turned clockwise)."""
    f = forward_vector(state.heading)
    right = np.array([-f[2], 0.0, f[0]])
    d = np.array([p[0] - state.position[0], 0.0, p[2] - state.position[2]])
    return float(d @ right), float(d @ f)


def _rect_points(obj, n: int = 13) -> np.ndarray:
    """A dense grid of floor points covering an object's footprint (edges included)."""
    u = np.linspace(-0.5, 0.5, n)
    lx, lz = np.meshgrid(u * obj.size[0], u * obj.size[2])
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    return np.stack([obj.position[0] + c * lx.ravel() + s * lz.ravel(), obj.position[2] - s * lx.ravel() + c * lz.ravel()], 1)


def _inside(obj, pts: np.ndarray) -> np.ndarray:
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    dx, dz = pts[:, 0] - obj.position[0], pts[:, 1] - obj.position[2]
    lx, lz = c * dx - s * dz, s * dx + c * dz
    return (np.abs(lx) <= obj.size[0] / 2 + 1e-9) & (np.abs(lz) <= obj.size[2] / 2 + 1e-9)


def _gap(a, b) -> float:
    pa, pb = _rect_points(a), _rect_points(b)
    if _inside(b, pa).any() or _inside(a, pb).any():
        return 0.0
    return float(np.sqrt(((pa[:, None, :] - pb[None, :, :]) ** 2).sum(-1)).min())


def _shows_colour(view: View, obj_id: int, name: str) -> bool:
    """At least 12 pixels and 25% of the object's pixels are its colour under some shade in [0.45, 1]."""
    p = view.rgb[view.semantic == obj_id].astype(float) / 255.0
    c = np.array(COLORS[name])
    shades = np.linspace(0.45, 1.0, 111)
    err = np.abs(p[:, None, :] - shades[None, :, None] * c[None, None, :]).max(-1).min(1)
    good = int((err <= 0.045).sum())
    return good >= 12 and good >= 0.25 * len(p)


def _in_frame(view: View, category: str) -> list[int]:
    return [int(i) for i in np.unique(view.semantic) if i >= 0 and view.scene.object(int(i)).category == category]


def _check_relation(view: View, kind: str, anchor_word: str) -> tuple[str, str]:
    """Assert one relation holds; returns (kind, anchor category or room kind)."""
    house, target, st, sem = view.scene, view.target, view.state, view.semantic
    tcols = np.nonzero(sem == target.instance_id)[1]
    if kind == "in_room":
        room = next(r for r in house.rooms if r.room_id == target.room_id)
        assert room.kind == anchor_word, (view.episode_id, anchor_word, room.kind)
        return kind, anchor_word
    if kind == "through_doorway":
        def room_of(x, z):
            return next(r.room_id for r in house.rooms if r.bounds[0] <= x <= r.bounds[2] and r.bounds[1] <= z <= r.bounds[3])
        here = room_of(st.position[0], st.position[2])
        assert here != target.room_id
        doors = [d for d in house.doors if {d.room_a, d.room_b} == {here, target.room_id}]
        assert doors, "no doorway joins the agent's room and the target's"
        ok = False
        for i in _in_frame(view, "door"):
            o = house.object(i)
            if any(math.hypot(o.position[0] - d.center[0], o.position[2] - d.center[2]) < 0.1 for d in doors):
                hc = np.nonzero(sem == i)[1]
                ok |= bool(hc.min() <= tcols.mean() <= hc.max())
        assert ok, "the doorway's header is not in view above the target"
        return kind, ""
    ids = _in_frame(view, anchor_word)
    assert len(ids) == 1, f"anchor {anchor_word!r} must be in view exactly once, got {ids}"
    anchor = house.object(ids[0])
    acols = np.nonzero(sem == anchor.instance_id)[1]
    (ts, ta), (as_, aa) = _cam(st, target.position), _cam(st, anchor.position)
    w = sem.shape[1]
    if kind in ("left_of", "right_of"):
        sign = 1 if kind == "left_of" else -1
        assert sign * (acols.mean() - tcols.mean()) >= 0.1 * w
        assert sign * (as_ / max(aa, 1e-3) - ts / max(ta, 1e-3)) > 0
    elif kind in ("in_front_of", "behind"):
        sign = 1 if kind == "in_front_of" else -1
        assert sign * (aa - ta) >= 0.9
        assert np.intersect1d(tcols, acols).size > 0
    elif kind == "next_to":
        assert 0.0 < _gap(target, anchor) <= 0.55
    elif kind == "on":
        t_bottom = min(b.center[1] - b.half_extents[1] for b in target.parts)
        a_top = max(b.center[1] + b.half_extents[1] for b in anchor.parts)
        assert abs(t_bottom - a_top) < 0.06
        assert _inside(anchor, np.array([[target.position[0], target.position[2]]]))[0]
    return kind, anchor_word


def check_sentence(view: View, e: Enrichment) -> None:
    """Re-derive everything the sentence states and compare with the claims."""
    target = view.target
    s = e.sentence
    assert not any(re.search(rf"\b{w}\b", s) for w in UNCERTAIN), s
    m = re.fullmatch(rf"move to the ((?:[a-z]+ )*?){re.escape(target.category)}(?: (.+))?", s)
    assert m, f"{s!r} does not keep the target {target.category!r}"
    target_pixels = int((view.semantic == target.instance_id).sum())
    assert target_pixels > 0
    stated: set[tuple[str, str]] = set()
    words = m.group(1).split()
    i = 0
    while i < len(words):
        two = " ".join(words[i:i + 2])
        if two in COLORS:
            name, i = two, i + 2
        else:
            name, i = words[i], i + 1
        if name in COLORS:
            assert name == target.color_name and _shows_colour(view, target.instance_id, name), (s, target.color_name)
            stated.add(("colour", name))
        elif name in ("large", "small"):
            spec = CATEGORIES[target.category]
            lo, hi = np.prod(spec.size_min), np.prod(spec.size_max)
            f = (np.prod(target.size) - lo) / (hi - lo)
            assert (f >= 0.75) if name == "large" else (f <= 0.25), (s, f)
            assert target_pixels >= 12, (s, target_pixels)  # big enough in view to judge
            stated.add(("size", name))
        else:
            material = "wood" if name == "wooden" else name
            assert material in MATERIALS and material == target.material_name, (s, target.material_name)
            assert target_pixels >= 12, (s, target_pixels)
            stated.add(("material", material))
    if m.group(2):
        rel = m.group(2)
        if rel == "through the doorway":
            stated.add(_check_relation(view, "through_doorway", ""))
        else:
            phrase = next(p for p in REL if rel.startswith(p + " "))
            stated.add(_check_relation(view, REL[phrase], rel[len(phrase) + 1:]))
    house = view.scene
    claimed = set()
    for c in e.claims:
        assert c.object_id == target.instance_id
        if c.kind in ("colour", "material", "size", "in_room"):
            claimed.add((c.kind, c.value))
        elif c.kind == "through_doorway":
            claimed.add((c.kind, ""))
        else:
            claimed.add((c.kind, house.object(c.anchor_id).category))
    assert claimed == stated, (s, claimed, stated)


def _run_acceptance(views: list[View]) -> dict[str, int]:
    enricher = GroundTruthEnricher()
    kinds: dict[str, int] = {}
    for k, v in enumerate(views):
        e = enricher.enrich(v, np.random.default_rng(k))
        assert isinstance(e, Enrichment), e
        check_sentence(v, e)
        for c in e.claims:
            kinds[c.kind] = kinds.get(c.kind, 0) + 1
    return kinds


def test_ground_truth_sentences_100() -> None:
    views = make_views([3, 5, 6, 7, 8], 20)
    assert len(views) >= 95
    kinds = _run_acceptance(views)
    # the mix really exercises attributes and relations, not just the base instruction
    assert {"colour", "material", "left_of", "in_room"} <= set(kinds), kinds


@pytest.mark.slow
def test_ground_truth_sentences_500() -> None:
    views = make_views(list(range(10, 30)), 25)
    assert len(views) >= 500
    kinds = _run_acceptance(views[:500])
    assert len(kinds) >= 8, kinds


def test_ground_truth_is_deterministic_and_varied() -> None:
    views = make_views([3], 12)
    en = GroundTruthEnricher()
    a = [en.enrich(v, np.random.default_rng(k)) for k, v in enumerate(views)]
    b = [en.enrich(v, np.random.default_rng(k)) for k, v in enumerate(views)]
    assert a == b
    assert len({e.style for e in a}) >= 3


def test_target_not_in_view_is_rejected() -> None:
    v = make_views([3], 1)[0]
    blank = View(v.episode_id, 0, v.base_instruction, v.target_id, v.scene, v.state, v.rgb, np.full_like(v.semantic, -1))
    r = GroundTruthEnricher().enrich(blank, np.random.default_rng(0))
    assert isinstance(r, Rejection) and r.reason == "target not in view"


@pytest.mark.parametrize("reply,reason", [
    ("", "empty"),
    ("   ", "empty"),
    ("I can't move to there", "cannot move there"),
    ("i cant move to there.", "cannot move there"),
    ("Move to the sofa. It is green.", "several sentences"),
    ("move to the sofa\nmove to the lamp", "several sentences"),
    ("- move to the sofa", "several sentences"),
    ("move to the sofa, then move to the lamp", "several sentences"),
    ("move to the lamp next to the sofa", "other target"),
    ("move to the chair", "other target"),
    ("move to the sofa that is probably green", "uncertainty word"),
    ("Move to the sofa around the corner.", "uncertainty word"),
    ("It seems the sofa is there", "uncertainty word"),
])
def test_rule_violations(reply: str, reason: str) -> None:
    assert rule_violation(reply, "sofa") == reason


@pytest.mark.parametrize("reply", ["Move to the green sofa.", "\"move to the sofa to the left of the lamp\"", "move to the sofa"])
def test_rule_accepts(reply: str) -> None:
    assert rule_violation(reply, "sofa") is None


# ----------------------------------------------------------------------------------- chat
@pytest.fixture(scope="module")
def view() -> View:
    return make_views([3], 1)[0]


def _settings(server: ChatServer, **kw) -> ChatSettings:
    base = dict(base_url=server.url, model="test-model", timeout_s=5.0, max_retries=2, backoff_s=0.01)
    base.update(kw)
    return ChatSettings(**base)


def test_chat_request_carries_prompts_and_image(view: View) -> None:
    with ChatServer([f"Move to the {view.target.category}."]) as server:
        enricher = ChatEnricher(_settings(server))
        out = enricher.enrich(view, np.random.default_rng(0))
        enricher.close()
    assert isinstance(out, Enrichment) and out.sentence == f"move to the {view.target.category}"
    body = server.requests[0]
    assert server.paths[0].endswith("/chat/completions") and body["model"] == "test-model"
    system, user = body["messages"]
    assert system["role"] == "system" and system["content"] == SYSTEM_PROMPT
    assert "You are a precise instruction rewriter for a mobile robot" in system["content"]
    assert "If the target object is NOT visible anywhere in the image, output exactly: I can't move to there" in system["content"]
    text = next(p["text"] for p in user["content"] if p["type"] == "text")
    assert text.startswith(f"Base instruction: {view.base_instruction}\n")
    assert "reply exactly: i cant move to there" in text
    url = next(p["image_url"]["url"] for p in user["content"] if p["type"] == "image_url")
    assert url.startswith("data:image/png;base64,")
    decoded = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))).convert("RGB"))
    assert np.array_equal(decoded, view.rgb)


def test_chat_malformed_replies_are_rejected_with_reason(view: View) -> None:
    cat = view.target.category
    other = next(c for c in ("sofa", "lamp", "bed") if c != cat)
    script = ["", "I can't move to there", f"Move to the {cat}. Then stop.", f"move to the {other}",
              f"move to the {cat}, maybe near the wall", f"Move to the {cat} on the left."]
    expected = ["empty", "cannot move there", "several sentences", "other target", "uncertainty word", None]
    with ChatServer(script) as server:
        enricher = ChatEnricher(_settings(server))
        got = [enricher.enrich(View(f"ep{i}", 0, view.base_instruction, view.target_id, view.scene, view.state,
                                    view.rgb, view.semantic), np.random.default_rng(0)) for i in range(len(script))]
        enricher.close()
    for r, want in zip(got, expected):
        if want is None:
            assert isinstance(r, Enrichment) and r.sentence == f"move to the {cat} on the left"
        else:
            assert isinstance(r, Rejection) and r.reason == want


def test_chat_retries_after_failures_with_backoff() -> None:
    waits: list[float] = []
    with ChatServer([Fail(500), Fail(429), "move to the sofa"]) as server:
        client = ChatClient(_settings(server, max_retries=3, backoff_s=0.5, backoff_max_s=0.8), sleep=waits.append)
        reply = client.complete([{"role": "user", "content": "hi"}], key="e1")
        client.close()
    assert reply.text == "move to the sofa" and reply.attempts == 3 and len(server.requests) == 3
    assert waits == [0.5, 0.8] and backoff_delays(ChatSettings(max_retries=4, backoff_s=1, backoff_max_s=5)) == [1, 2, 4, 5]


def test_chat_timeout_then_retry() -> None:
    with ChatServer([Stall(2.0, "move to the slow sofa"), "move to the sofa"]) as server:
        client = ChatClient(_settings(server, timeout_s=0.3, max_retries=1, backoff_s=0.0))
        reply = client.complete([{"role": "user", "content": "hi"}], key="e1")
        client.close()
    # the stalled answer was given up on (its text never arrives) and the retry's answer taken
    assert reply.text == "move to the sofa" and reply.attempts == 2 and len(server.requests) == 2


def test_chat_gives_up_and_non_retryable_errors() -> None:
    with ChatServer([Fail(503)] * 3) as server:
        client = ChatClient(_settings(server, max_retries=2), sleep=lambda s: None)
        with pytest.raises(ChatError, match="after 3 attempts.*HTTP 503"):
            client.complete([{"role": "user", "content": "hi"}], key="e1")
        assert client.requests_sent == 3
    with ChatServer([Fail(404), "never"]) as server:
        client = ChatClient(_settings(server, max_retries=3), sleep=lambda s: None)
        with pytest.raises(ChatError, match="HTTP 404"):
            client.complete([{"role": "user", "content": "hi"}], key="e1")
        assert len(server.requests) == 1


def test_chat_cache_makes_rerun_free(tmp_path, view: View) -> None:
    views = [View(f"ep{i}", 0, view.base_instruction, view.target_id, view.scene, view.state, view.rgb, view.semantic)
             for i in range(3)]
    reply = f"move to the {view.target.category}"
    with ChatServer(default=reply) as server:
        settings = _settings(server, cache_dir=str(tmp_path / "cache"))
        first = ChatEnricher(settings)
        a = [first.enrich(v, np.random.default_rng(0)) for v in views]
        first.close()
        assert len(server.requests) == 3
        second = ChatEnricher(settings)
        b = [second.enrich(v, np.random.default_rng(0)) for v in views]
        assert len(server.requests) == 3 and second.client.requests_sent == 0 and second.client.cache_hits == 3
        # a different prompt (another base instruction) is a different question: asked once more
        other = View("ep0", 0, "move to the lamp", view.target_id, view.scene, view.state, view.rgb, view.semantic)
        second.enrich(other, np.random.default_rng(0))
        second.close()
        assert len(server.requests) == 4
    assert a == b
    assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == ["ep0_0", "ep1_0", "ep2_0"]


def test_chat_settings_errors(monkeypatch) -> None:
    monkeypatch.delenv("NAVMEM_CHAT_BASE_URL", raising=False)
    monkeypatch.delenv("NAVMEM_CHAT_MODEL", raising=False)
    from navmem.errors import NavmemError

    with pytest.raises(NavmemError, match="NAVMEM_CHAT_BASE_URL"):
        ChatClient(ChatSettings(model="m"))
    with pytest.raises(NavmemError, match="NAVMEM_CHAT_MODEL"):
        ChatClient(ChatSettings(base_url="http://127.0.0.1:1/v1"))
    monkeypatch.setenv("NAVMEM_CHAT_BASE_URL", "http://127.0.0.1:1/v1")
    monkeypatch.setenv("NAVMEM_CHAT_MODEL", "env-model")
    client = ChatClient(ChatSettings())
    assert client.base_url == "http://127.0.0.1:1/v1" and client.model == "env-model"
