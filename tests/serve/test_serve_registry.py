"""The bounds of the server's open episodes, with an injected clock; the bomb refused from its header."""

from __future__ import annotations

import base64

import pytest

from navmem.serve.protocol import ServeError

pytest.importorskip("pydantic")


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _registry(**kw):
    from navmem.serve.registry import EpisodeRegistry

    clock = Clock()
    return EpisodeRegistry(kw.get("max_episodes", 2), kw.get("idle", 10.0), kw.get("max_steps", 3), clock=clock), clock


def _refused(fn, status: int) -> str:
    with pytest.raises(ServeError) as err:
        fn()
    assert err.value.status == status
    return err.value.message


def test_full_refuses_until_an_idle_one_expires_and_then_names_why() -> None:
    reg, clock = _registry()
    a, b = reg.open("agent-a", (32, 32), ()), reg.open("agent-b", (32, 32), ())
    assert a.eid != b.eid and len(a.eid) == 32
    assert "too many episodes (at most 2)" in _refused(lambda: reg.open("c", (32, 32), ()), 429)
    clock.now = 5.0
    reg.end_step(reg.begin_step(b.eid), counted=True)  # b used at t=5
    clock.now = 10.5  # a idle 10.5 s > 10, b idle 5.5 s
    c = reg.open("agent-c", (32, 32), ())
    assert reg.ids() == [b.eid, c.eid]
    assert "expired after 10 s idle" in _refused(lambda: reg.begin_step(a.eid), 410)
    reg.close(b.eid)
    assert "was closed" in _refused(lambda: reg.begin_step(b.eid), 410)
    assert "unknown episode" in _refused(lambda: reg.begin_step("f" * 32), 404)


def test_one_step_at_a_time_and_at_most_max_steps_between_resets() -> None:
    reg, _ = _registry(max_steps=2)
    ep = reg.open("agent", (32, 32), ())
    live = reg.begin_step(ep.eid)
    assert "already in flight" in _refused(lambda: reg.begin_step(ep.eid), 409)
    assert "in flight" in _refused(lambda: reg.replace(ep.eid, "other", (32, 32), ()), 409)
    assert reg.end_step(live, counted=True) == 0
    assert reg.end_step(reg.begin_step(ep.eid), counted=False) == 0  # a refused step is not counted
    assert reg.end_step(reg.begin_step(ep.eid), counted=True) == 1
    assert "reached its 2 steps" in _refused(lambda: reg.begin_step(ep.eid), 409)
    fresh = reg.replace(ep.eid, "agent-2", (32, 32), ())
    assert fresh.eid == ep.eid and fresh.steps == 0 and fresh.agent == "agent-2"


def test_a_bomb_is_refused_from_its_header_before_any_pixel() -> None:
    from test_serve_hostile import _bomb

    from navmem.serve.frames import decode_rgb
    from navmem.serve.protocol import Image

    image = Image(encoding="png", data=base64.b64encode(_bomb()).decode())
    message = _refused(lambda: decode_rgb(image, "rgb", (32, 32)), 422)
    assert "50000x50000" in message and len(_bomb()) < 1000
