"""Object categories: coverage, consistency, part structure and the world transform of build_parts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navmem.errors import NavmemError
from navmem.scene.categories import (
    CATEGORIES, COLORS, MATERIALS, PLACEMENTS, ROOM_KINDS, build_parts, category,
)
from navmem.scene.furnishing import FURNISHING, RELATIONS


def _local_parts(name: str, size: tuple[float, float, float]) -> list[tuple[np.ndarray, np.ndarray]]:
    """(min corner, max corner) of each part in the object frame, via build_parts at the origin, yaw 0."""
    out = []
    for b in build_parts(name, size, (0.0, 0.0, 0.0), 0.0, (1.0, 0.0, 0.0)):
        c, h = np.array(b.center), np.array(b.half_extents)
        out.append((c - h, c + h))
    return out


def test_at_least_forty_categories_with_readable_names() -> None:
    assert len(CATEGORIES) >= 40
    for name in CATEGORIES:
        assert name == name.lower() and "_" not in name and name.strip() == name


def test_specs_are_consistent() -> None:
    for name, spec in CATEGORIES.items():
        assert spec.name == name
        assert spec.placement in PLACEMENTS, name
        assert spec.rooms and set(spec.rooms) <= set(ROOM_KINDS), name
        assert spec.colors and all(c in COLORS for c in spec.colors), name
        assert spec.materials and all(m in MATERIALS for m in spec.materials), name
        assert all(0 < lo <= hi for lo, hi in zip(spec.size_min, spec.size_max)), name
        assert all(0.0 <= v <= 1.0 for rgb in COLORS.values() for v in rgb)
        if spec.placement == "on_surface":
            assert spec.hosts and all(h in CATEGORIES for h in spec.hosts), name
        if spec.placement == "on_wall":
            assert 0.5 < spec.mount_height[0] <= spec.mount_height[1] < 2.2, name


def test_furnishing_uses_known_categories_in_their_rooms() -> None:
    assert set(FURNISHING) == set(ROOM_KINDS)
    for kind, entries in FURNISHING.items():
        for e in entries:
            spec = category(e.category)
            assert kind in spec.rooms, (kind, e.category)
            assert e.relation in RELATIONS
            if e.relation == "on":
                assert e.host in spec.hosts, (kind, e.category, e.host)
            if spec.placement == "on_surface":
                assert e.relation == "on", (kind, e.category)


@pytest.mark.parametrize("which", ["size_min", "size_max"])
def test_parts_fill_but_never_exceed_the_size(which: str) -> None:
    for name, spec in CATEGORIES.items():
        w, h, d = getattr(spec, which)
        parts = _local_parts(name, (w, h, d))
        lo = np.min([p[0] for p in parts], axis=0)
        hi = np.max([p[1] for p in parts], axis=0)
        assert (lo >= np.array([-w / 2, 0.0, -d / 2]) - 1e-9).all(), name
        assert (hi <= np.array([w / 2, h, d / 2]) + 1e-9).all(), name
        # the parts span the whole size in every axis (the size is the object's real extent)
        assert np.allclose(hi - lo, (w, h, d), atol=0.03), (name, hi - lo)


def _legs(name: str, size: tuple[float, float, float]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Thin parts standing on the floor."""
    return [p for p in _local_parts(name, size) if p[0][1] < 1e-9 and max(p[1][0] - p[0][0], p[1][2] - p[0][2]) < 0.1]


def test_tables_stand_on_four_legs_under_a_top() -> None:
    for name in ("dining table", "coffee table", "side table"):
        size = CATEGORIES[name].size_max
        assert len(_legs(name, size)) == 4, name
        parts = _local_parts(name, size)
        tops = [p for p in parts if abs(p[1][1] - size[1]) < 1e-9 and p[1][0] - p[0][0] > 0.9 * size[0]]
        assert tops, name


def test_chair_has_seat_legs_and_back() -> None:
    size = CATEGORIES["chair"].size_max
    parts = _local_parts("chair", size)
    assert len(_legs("chair", size)) == 4
    seat_top = 0.46
    back = [p for p in parts if p[1][1] > seat_top + 0.2 and p[1][2] < 0.0]  # rises behind (-z)
    assert back, "a chair needs a backrest at its back"
    office = _local_parts("office chair", CATEGORIES["office chair"].size_max)
    assert any(p[1][1] > 0.8 for p in office)


def test_sofa_has_base_back_and_two_arms() -> None:
    w, h, d = CATEGORIES["sofa"].size_max
    parts = _local_parts("sofa", (w, h, d))
    arms = [p for p in parts if p[1][0] - p[0][0] < 0.25 and p[1][1] > 0.5]
    assert len(arms) == 2 and {np.sign(a[0][0] + a[1][0]) for a in arms} == {-1.0, 1.0}
    assert any(p[1][1] == pytest.approx(h) and p[1][0] - p[0][0] == pytest.approx(w) for p in parts)


def test_lamp_and_plant_and_bed_structure() -> None:
    assert len(_local_parts("lamp", CATEGORIES["lamp"].size_max)) == 3  # base, pole, shade
    assert len(_local_parts("plant", CATEGORIES["plant"].size_max)) >= 3  # pot and foliage blocks
    bed = _local_parts("bed", CATEGORIES["bed"].size_max)
    head = max(bed, key=lambda p: p[1][1])
    assert head[1][2] < 0.0  # the headboard is the tallest part, at the back


def test_build_parts_rotates_and_translates() -> None:
    # yaw +90 degrees maps the local front (+z) to world +x (same sense as the agent's heading)
    size = (1.0, 0.8, 0.5)
    pos = (2.0, 0.3, -1.0)
    local = build_parts("sofa", size, (0.0, 0.0, 0.0), 0.0, (0.1, 0.2, 0.3))
    world = build_parts("sofa", size, pos, math.pi / 2, (0.1, 0.2, 0.3))
    for a, b in zip(local, world):
        lx, ly, lz = a.center
        assert b.center == pytest.approx((pos[0] + lz, pos[1] + ly, pos[2] - lx))
        assert b.half_extents == a.half_extents and b.yaw == pytest.approx(math.pi / 2)
    assert world[0].color == (0.1, 0.2, 0.3)  # the main part takes the object's colour


def test_unknown_category_and_bad_size_raise() -> None:
    with pytest.raises(NavmemError, match="unknown object category 'spaceship'"):
        category("spaceship")
    with pytest.raises(NavmemError, match="positive"):
        build_parts("sofa", (1.0, 0.0, 1.0), (0, 0, 0), 0.0, (1, 1, 1))
