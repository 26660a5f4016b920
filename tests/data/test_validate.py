"""Cross-validation filters: each reason against an independent computation, the chat filter, the summary."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from chat_server import ChatServer
from data_helpers import start_views
from matplotlib.path import Path as MplPath
from scipy.spatial import ConvexHull

from navmem.data.chat import ChatClient, ChatSettings
from navmem.data.pipelines.enrich import Claim, Enrichment, GroundTruthEnricher, View
from navmem.data.pipelines.validate import (
    CHAT_REJECTED,
    CHAT_UNCLEAR,
    REASONS,
    VALIDATOR_SYSTEM,
    ValidationConfig,
    ValidationSummary,
    Validator,
    silhouette,
    summarise,
    verify_claim,
    visible_fraction,
)
from navmem.errors import NavmemError
from navmem.scene.categories import COLORS
from navmem.sim.base import SimConfig

SIZE = 96
SIM = SimConfig(width=SIZE, height=SIZE)
NO_FILTERS = ValidationConfig(filters=())


@pytest.fixture(scope="module")
def views() -> list[View]:
    out = start_views((3, 5), 12, 2, SIZE)
    assert len(out) >= 20
    return out


def base_sentence(view: View) -> Enrichment:
    return Enrichment(view.base_instruction)


def _projected_silhouette(view: View, config: SimConfig) -> np.ndarray | None:
    """The target's boxes projected with the pinhole model and filled; None if a corner is behind the camera."""
    w, h = config.width, config.height
    tan_h = math.tan(math.radians(config.hfov_deg) / 2)
    tan_v = tan_h * h / w
    hd = view.state.heading
    fwd = np.array([-math.sin(hd), 0.0, -math.cos(hd)])
    right = np.array([math.cos(hd), 0.0, -math.sin(hd)])
    eye = np.array([view.state.position[0], config.camera_height, view.state.position[2]])
    jj, ii = np.mgrid[0:h, 0:w]
    centres = np.stack([ii.ravel() + 0.5, jj.ravel() + 0.5], 1)
    mask = np.zeros(h * w, bool)
    for box in view.target.parts:
        c, s = math.cos(box.yaw), math.sin(box.yaw)
        corners = []
        for sx in (-1, 1):
            for sy in (-1, 1):
                for sz in (-1, 1):
                    lx, ly, lz = sx * box.half_extents[0], sy * box.half_extents[1], sz * box.half_extents[2]
                    p = np.array([box.center[0] + c * lx + s * lz, box.center[1] + ly, box.center[2] - s * lx + c * lz]) - eye
                    ahead = p @ fwd
                    if ahead <= 0.05:
                        return None
                    u = ((p @ right) / ahead / tan_h + 1) * w / 2
                    v = (1 - p[1] / ahead / tan_v) * h / 2
                    corners.append((u, v))
        pts = np.array(corners)
        hull = pts[ConvexHull(pts).vertices]
        mask |= MplPath(hull).contains_points(centres)
    return mask.reshape(h, w)


def test_silhouette_matches_projection_and_fraction(views: list[View]) -> None:
    checked = 0
    for v in views:
        ref = _projected_silhouette(v, SIM)
        if ref is None or ref.sum() < 60:
            continue
        sil = silhouette(v, SIM)
        iou = (sil & ref).sum() / (sil | ref).sum()
        assert iou > 0.85, (v.episode_id, iou)
        seen = (v.semantic == v.target_id).sum()
        assert visible_fraction(v, SIM) == pytest.approx(min(1.0, seen / ref.sum()), abs=0.12)
        checked += 1
    assert checked >= 5


def test_too_small_follows_the_pixel_count(views: list[View]) -> None:
    cfg = ValidationConfig(filters=("too_small",), min_target_pixels=60, min_target_fraction=0.0)
    val = Validator(cfg, SIM)
    outcomes = set()
    for v in views:
        n = int((v.semantic == v.target_id).sum())
        got = val.check(v, base_sentence(v))
        assert got == (REASONS["too_small"] if n < 60 else None), (n, got)
        outcomes.add(got)
    assert len(outcomes) == 2  # both branches exercised


def test_occlusion_by_hiding_half_the_target(views: list[View]) -> None:
    val = Validator(ValidationConfig(filters=("occluded",), min_visible_fraction=0.5), SIM)
    v = max(views, key=lambda v: visible_fraction(v, SIM))
    assert visible_fraction(v, SIM) > 0.9 and val.check(v, base_sentence(v)) is None
    rows, cols = np.nonzero(v.semantic == v.target_id)
    cut = np.median(cols)
    occluder = next(o.instance_id for o in v.scene.objects if o.category == "wall")
    sem = v.semantic.copy()
    hide = cols <= cut + 0.5 * (cols.max() - cut)  # well over half the target's pixels
    sem[rows[hide], cols[hide]] = occluder
    covered = replace(v, semantic=sem)
    assert visible_fraction(covered, SIM) < 0.5
    assert val.check(covered, base_sentence(covered)) == REASONS["occluded"]


def test_not_unique_when_another_of_its_category_shows(views: list[View]) -> None:
    val = Validator(ValidationConfig(filters=("not_unique",)), SIM)
    for v in views:
        twin = next((o for o in v.scene.objects if o.category == v.target.category and o.instance_id != v.target_id), None)
        if twin is None:
            continue
        assert val.check(v, base_sentence(v)) is None  # Stage 1 already demands uniqueness in view
        sem = v.semantic.copy()
        sem[0, 0] = twin.instance_id
        assert val.check(replace(v, semantic=sem), base_sentence(v)) == REASONS["not_unique"]
        return
    pytest.fail("no target with a same-category twin in these houses")


def test_names_something_not_visible(views: list[View]) -> None:
    val = Validator(ValidationConfig(filters=("not_visible",)), SIM)
    v = views[0]
    cats_in_view = {v.scene.object(int(i)).category for i in np.unique(v.semantic) if i >= 0}
    absent = next(c for c in ("piano", "bathtub", "fridge", "bed", "toilet") if c not in cats_in_view)
    anchor = next(v.scene.object(int(i)).category for i in np.unique(v.semantic)
                  if i >= 0 and v.scene.object(int(i)).category not in ("wall", "floor", "ceiling", "door", v.target.category))
    cat = v.target.category
    assert val.check(v, Enrichment(f"move to the {cat} next to the {anchor}")) is None
    assert val.check(v, Enrichment(f"move to the {cat} next to the {absent}")) == REASONS["not_visible"]
    if "door" not in cats_in_view:
        assert val.check(v, Enrichment(f"move to the {cat} through the doorway")) == REASONS["not_visible"]


def test_false_claims_and_wrong_attributes(views: list[View]) -> None:
    val = Validator(ValidationConfig(filters=("claims",)), SIM)
    en = GroundTruthEnricher()
    for k, v in enumerate(views):
        e = en.enrich(v, np.random.default_rng(k))
        assert val.check(v, e) is None  # the enricher's own claims hold
        assert all(verify_claim(v, c) for c in e.claims)
    v = views[0]
    t = v.target
    wrong_colour = next(c for c in COLORS if c != t.color_name and c not in t.color_name and t.color_name not in c)
    bad = Enrichment(f"move to the {wrong_colour} {t.category}", (Claim("colour", t.instance_id, wrong_colour),), "attribute")
    assert val.check(v, bad) == REASONS["claims"] and not verify_claim(v, bad.claims[0])
    # chat sentences carry no claims: their colour words and rooms are checked against the scene graph
    assert val.check(v, Enrichment(f"move to the {wrong_colour} {t.category}", source="chat")) == REASONS["claims"]
    room = next(r.kind for r in v.scene.rooms if r.room_id == t.room_id)
    other_room = next(k for k in ("kitchen", "bathroom", "bedroom", "office") if k != room)
    assert val.check(v, Enrichment(f"move to the {t.category} in the {other_room}", source="chat")) == REASONS["claims"]
    assert val.check(v, Enrichment(f"move to the {t.category} in the {room}", source="chat")) is None


def test_chat_filter_verdicts(views: list[View]) -> None:
    v = views[0]
    with ChatServer(["Yes.", "No, the sofa is not visible", "I am not sure"]) as server:
        client = ChatClient(ChatSettings(base_url=server.url, model="judge", max_retries=0))
        val = Validator(NO_FILTERS, SIM, chat=client)
        got = [val.check(replace(v, episode_id=f"e{i}"), base_sentence(v)) for i in range(3)]
        client.close()
    assert got == [None, CHAT_REJECTED, CHAT_UNCLEAR]
    system, user = server.requests[0]["messages"]
    assert system["content"] == VALIDATOR_SYSTEM
    assert user["content"][0]["text"].startswith(f"Instruction: {v.base_instruction}")
    assert user["content"][1]["image_url"]["url"].startswith("data:image/png;base64,")


def test_filters_run_in_order_and_summary(views: list[View]) -> None:
    val = Validator(ValidationConfig(min_target_pixels=10_000), SIM)
    reasons = [val.check(v, base_sentence(v)) for v in views]
    assert set(reasons) == {REASONS["too_small"]}  # the first filter decides
    s = summarise([None, None, "target occluded", "target too small", "target occluded"])
    assert s.kept == 2 and s.rejected == {"target occluded": 2, "target too small": 1} and s.total == 5
    other = ValidationSummary(kept=1)
    other.add("chat: rejected")
    s.merge(other)
    assert s.to_dict() == {"kept": 3, "rejected": {"chat: rejected": 1, "target occluded": 2, "target too small": 1},
                           "total": 7}
    table = s.format().splitlines()
    assert table[0].split()[:2] == ["kept", "3"] and table[1].startswith("target occluded") and "total" in table[-1]


def test_unknown_filter_is_an_error() -> None:
    with pytest.raises(NavmemError, match="unknown validation filter.*'blurry'"):
        ValidationConfig(filters=("too_small", "blurry"))
