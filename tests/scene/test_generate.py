"""Generated houses: exact JSON round trip, determinism, layout, doors, furniture and walkability.

Geometry checks use their own computations (polygon clipping, matplotlib paths, binary dilation),
not the generator's separating-axis test or its occupancy grid.
"""

from __future__ import annotations

import hashlib
import math
import os
import subprocess
import sys
from collections import deque

import numpy as np
import pytest
from matplotlib.path import Path as MplPath
from scipy import ndimage

from navmem.errors import NavmemError
from navmem.scene.categories import CATEGORIES, COLORS, MATERIALS
from navmem.scene.generate import generate_house
from navmem.scene.house import STRUCTURAL_CATEGORIES, Box, House


def _corners(box: Box) -> np.ndarray:
    """Footprint corners (x, z), counter-clockwise in (x, z) order, from centre, half sizes and yaw."""
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    ex = np.array([c, -s]) * box.half_extents[0]  # the box's local x axis in world (x, z)
    ez = np.array([s, c]) * box.half_extents[2]  # local z axis
    ctr = np.array([box.center[0], box.center[2]])
    return np.array([ctr - ex - ez, ctr + ex - ez, ctr + ex + ez, ctr - ex + ez])


def _obj_footprint(obj) -> Box:
    """The object's whole footprint as one box from its recorded position, size and yaw."""
    return Box(obj.position, (obj.size[0] / 2, obj.size[1] / 2, obj.size[2] / 2), obj.yaw, (0, 0, 0))


def _clip_area(a: np.ndarray, b: np.ndarray) -> float:
    """Area of the intersection of two convex polygons (Sutherland-Hodgman)."""
    def signed(poly: np.ndarray) -> float:
        x, y = poly[:, 0], poly[:, 1]
        return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))

    if signed(b) < 0:
        b = b[::-1]
    out = list(a)
    for i in range(len(b)):
        p, q = b[i], b[(i + 1) % len(b)]
        inside = lambda r: (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]) >= 0  # noqa: E731
        src, out = out, []
        for j in range(len(src)):
            cur, prev = src[j], src[j - 1]
            if inside(cur):
                if not inside(prev):
                    out.append(_intersect(prev, cur, p, q))
                out.append(cur)
            elif inside(prev):
                out.append(_intersect(prev, cur, p, q))
        if not out:
            return 0.0
    return abs(signed(np.array(out)))


def _intersect(a: np.ndarray, b: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    d1, d2 = b - a, q - p
    t = ((p[0] - a[0]) * d2[1] - (p[1] - a[1]) * d2[0]) / (d1[0] * d2[1] - d1[1] * d2[0])
    return a + t * d1


def _floor_standing(house: House) -> list:
    return [o for o in house.objects if not o.is_structural and CATEGORIES[o.category].placement in ("wall", "free")]


def test_json_round_trip_is_exact(house: House, small_house: House) -> None:
    for h in (house, small_house):
        back = House.from_json(h.to_json())
        assert back == h
        assert back.to_json() == h.to_json()


def test_same_seed_same_house_and_different_seeds_differ() -> None:
    a, b = generate_house(11), generate_house(11)
    assert a == b and a.to_json() == b.to_json()
    assert generate_house(12).to_json() != a.to_json()
    assert generate_house(11, num_rooms=5) == generate_house(11, num_rooms=5)


def test_same_house_in_another_process() -> None:
    """Nothing depends on hash randomisation or process state."""
    code = "import hashlib; from navmem.scene.generate import generate_house as g; " \
           "print(hashlib.sha256(g(4, num_rooms=5).to_json().encode()).hexdigest())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONHASHSEED": "12345"})
    assert out.stdout.strip() == hashlib.sha256(generate_house(4, num_rooms=5).to_json().encode()).hexdigest()


def test_room_counts_and_errors() -> None:
    counts = {len(generate_house(s).rooms) for s in range(8)}
    assert counts <= set(range(4, 13)) and len(counts) > 2
    for n in (4, 7, 12):
        assert len(generate_house(5, num_rooms=n).rooms) == n
    for bad in (3, 13, 0, -1):
        with pytest.raises(NavmemError, match=f"num_rooms must be an integer in 4..12, got {bad}"):
            generate_house(1, num_rooms=bad)
    with pytest.raises(NavmemError, match="seed"):
        generate_house(-4)


def test_generator_config_is_stored(house: House) -> None:
    g = house.generator
    assert g["seed"] == 3 and g["num_rooms"] == len(house.rooms) and g["version"] >= 1
    assert g["num_rooms_requested"] is None and generate_house(2, 5).generator["num_rooms_requested"] == 5
    assert 2.6 <= house.wall_height <= 2.8 and g["wall_height"] == house.wall_height


def test_rooms_tile_the_footprint_and_have_kinds(house: House) -> None:
    x0, z0, x1, z1 = house.bounds
    area = sum((r.bounds[2] - r.bounds[0]) * (r.bounds[3] - r.bounds[1]) for r in house.rooms)
    assert area == pytest.approx((x1 - x0) * (z1 - z0))
    kinds = {r.kind for r in house.rooms}
    assert {"living room", "kitchen", "bedroom", "bathroom"} <= kinds
    assert [r.room_id for r in house.rooms] == list(range(len(house.rooms)))


def _door_on_shared_wall(house: House, door) -> bool:
    a, b = house.rooms[door.room_a].bounds, house.rooms[door.room_b].bounds
    x, z, half = door.center[0], door.center[2], door.width / 2
    if door.axis == "x":  # wall at constant z
        shared = (a[3] == b[1] or a[1] == b[3]) and abs(z - (a[3] if a[3] == b[1] else a[1])) < 1e-9
        lo, hi = max(a[0], b[0]), min(a[2], b[2])
        return shared and lo <= x - half and x + half <= hi
    shared = (a[2] == b[0] or a[0] == b[2]) and abs(x - (a[2] if a[2] == b[0] else a[0])) < 1e-9
    lo, hi = max(a[1], b[1]), min(a[3], b[3])
    return shared and lo <= z - half and z + half <= hi


@pytest.mark.parametrize("seed", [0, 3, 8, 21])
def test_every_room_reachable_through_doors(seed: int) -> None:
    h = generate_house(seed)
    adj: dict[int, set[int]] = {r.room_id: set() for r in h.rooms}
    for d in h.doors:
        assert 0.9 <= d.width <= 1.2
        assert _door_on_shared_wall(h, d), d
        adj[d.room_a].add(d.room_b)
        adj[d.room_b].add(d.room_a)
    seen, todo = {0}, deque([0])
    while todo:
        for j in adj[todo.popleft()] - seen:
            seen.add(j)
            todo.append(j)
    assert seen == set(adj)
    assert len(h.doors) >= len(h.rooms) - 1


def test_structure_boxes(house: House) -> None:
    cats = [o.category for o in house.objects if o.is_structural]
    assert cats.count("floor") == len(house.rooms) == cats.count("ceiling")
    assert cats.count("door") == len(house.doors)
    for o in house.objects:
        if o.category == "wall":
            (b,) = o.parts
            assert min(b.half_extents[0], b.half_extents[2]) * 2 == pytest.approx(0.1)
            assert b.center[1] + b.half_extents[1] == pytest.approx(house.wall_height)
        elif o.category == "floor":
            assert o.parts[0].center[1] + o.parts[0].half_extents[1] == pytest.approx(0.0)
        elif o.category == "door":  # a header from 2.1 m up to the ceiling
            assert o.parts[0].center[1] - o.parts[0].half_extents[1] == pytest.approx(2.1)
    # no wall crosses a doorway opening below the header
    walls = [o.parts[0] for o in house.objects if o.category == "wall"]
    for d in house.doors:
        x, z = d.center[0], d.center[2]
        for b in walls:
            assert not (abs(x - b.center[0]) < b.half_extents[0] and abs(z - b.center[2]) < b.half_extents[2])


def test_objects_are_labelled_and_ids_unique(house: House) -> None:
    ids = [o.instance_id for o in house.objects]
    assert len(ids) == len(set(ids)) and min(ids) >= 1
    for o in house.objects:
        if o.is_structural:
            assert o.category in STRUCTURAL_CATEGORIES
            continue
        assert o.category in CATEGORIES and o.color_name in COLORS and o.material_name in MATERIALS
        assert o.color_name in CATEGORIES[o.category].colors
        assert 0 <= o.room_id < len(house.rooms)
        assert house.rooms[o.room_id].kind in CATEGORIES[o.category].rooms
        assert o.parts


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_six_room_house_holds_thirty_objects(seed: int) -> None:
    h = generate_house(seed, num_rooms=6)
    furniture = [o for o in h.objects if not o.is_structural]
    assert len(furniture) >= 30
    assert len({o.category for o in furniture}) >= 15


@pytest.mark.parametrize("seed", [3, 7, 13])
def test_footprints_never_overlap(seed: int) -> None:
    objs = _floor_standing(generate_house(seed))
    polys = [_corners(_obj_footprint(o)) for o in objs]
    for i in range(len(objs)):
        for j in range(i + 1, len(objs)):
            assert _clip_area(polys[i], polys[j]) < 1e-6, (objs[i].category, objs[j].category)


@pytest.mark.parametrize("seed", [3, 7])
def test_objects_inside_their_room(seed: int) -> None:
    h = generate_house(seed)
    for o in h.objects:
        if o.is_structural:
            continue
        x0, z0, x1, z1 = h.rooms[o.room_id].bounds
        for b in o.parts:
            c = _corners(b)
            assert (c[:, 0] >= x0 - 1e-6).all() and (c[:, 0] <= x1 + 1e-6).all(), o.category
            assert (c[:, 1] >= z0 - 1e-6).all() and (c[:, 1] <= z1 + 1e-6).all(), o.category
        # the recorded footprint holds every part
        fp = MplPath(_corners(_obj_footprint(o)))
        pts = np.concatenate([_corners(b) for b in o.parts])
        assert fp.contains_points(pts, radius=1e-6).all() or fp.contains_points(pts, radius=-1e-6).all(), o.category


def _walkable(house: House, cell: float = 0.05, radius: float = 0.18) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Free cells after inflating every body-band footprint by the radius; with the cell centres."""
    x0, z0, x1, z1 = house.bounds
    xs = np.arange(x0 + cell / 2, x1, cell)
    zs = np.arange(z0 + cell / 2, z1, cell)
    gx, gz = np.meshgrid(xs, zs)
    pts = np.stack([gx.ravel(), gz.ravel()], axis=1)
    occ = np.zeros(gx.size, dtype=bool)
    for o in house.objects:
        for b in o.parts:
            lo, hi = b.center[1] - b.half_extents[1], b.center[1] + b.half_extents[1]
            if hi > 0.05 and lo < 1.5:
                occ |= MplPath(_corners(b)).contains_points(pts)
    occ = occ.reshape(gx.shape)
    k = int(math.ceil(radius / cell))
    yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
    disk = (xx ** 2 + yy ** 2) * cell ** 2 <= radius ** 2
    free = ~ndimage.binary_dilation(occ, structure=disk)
    return free, gx, gz


@pytest.mark.parametrize("seed", [3, 5])
def test_house_is_walkable(seed: int) -> None:
    h = generate_house(seed)
    free, gx, gz = _walkable(h)
    labels, n = ndimage.label(free, structure=np.ones((3, 3)))
    assert n >= 1
    main = labels == np.argmax(np.bincount(labels.ravel())[1:]) + 1
    cell = 0.05
    for d in h.doors:  # every doorway lies in the one big walkable region
        r = int((d.center[2] - h.bounds[1]) // cell)
        c = int((d.center[0] - h.bounds[0]) // cell)
        assert main[r - 1:r + 2, c - 1:c + 2].any(), d
    for room in h.rooms:
        x0, z0, x1, z1 = room.bounds
        m = (gx > x0) & (gx < x1) & (gz > z0) & (gz < z1)
        assert (main & m).sum() >= 0.85 * (free & m).sum(), room.kind  # few unreachable pockets
        assert (main & m).sum() >= 0.25 * m.sum(), room.kind  # and the furniture leaves room to walk
    # every floor-standing object has a walkable cell within 0.7 m of its footprint
    for o in _floor_standing(h):
        near = MplPath(_corners(Box(o.position, (o.size[0] / 2 + 0.7, 0, o.size[2] / 2 + 0.7), o.yaw, (0, 0, 0))))
        inside = near.contains_points(np.stack([gx[main], gz[main]], axis=1))
        assert inside.any(), o.category


def _wall_boxes(house: House) -> tuple[np.ndarray, np.ndarray]:
    """(min corners, max corners) of every wall and door-header box (all axis-aligned)."""
    boxes = [b for o in house.objects if o.category in ("wall", "door") for b in o.parts]
    assert all(b.yaw == 0.0 for b in boxes)
    lo = np.array([np.subtract(b.center, b.half_extents) for b in boxes])
    hi = np.array([np.add(b.center, b.half_extents) for b in boxes])
    return lo, hi


@pytest.mark.parametrize("seed", range(0, 40, 3))
def test_wall_boxes_never_overlap(seed: int) -> None:
    # Overlapping boxes share coplanar faces, which z-fight: the renderers then disagree on the id.
    lo, hi = _wall_boxes(generate_house(seed))
    overlap = (np.minimum(hi[:, None], hi[None]) - np.maximum(lo[:, None], lo[None]) > 1e-6).all(-1)
    np.fill_diagonal(overlap, False)
    assert not overlap.any(), f"{int(overlap.sum()) // 2} overlapping wall box pairs"


@pytest.mark.parametrize("seed", range(0, 40, 3))
def test_walls_close_every_room_edge_but_the_doorways(seed: int) -> None:
    # Independent of the generator's junction rules: sample each room edge's full wall slab (centre
    # line and both faces, corners included) every 2 cm; outside doorways every point is inside a wall
    # box, inside a doorway none is below the header.
    house = generate_house(seed)
    lo, hi = _wall_boxes(house)
    is_wall = np.array([o.category == "wall" for o in house.objects if o.category in ("wall", "door")])
    t = 0.05 - 1e-4
    for room in house.rooms:
        x0, z0, x1, z1 = room.bounds
        for axis, fixed, a, b in (("x", z0, x0, x1), ("x", z1, x0, x1), ("z", x0, z0, z1), ("z", x1, z0, z1)):
            along = np.arange(a - t, b + t, 0.02)
            for across in (-t, 0.0, t):
                if axis == "x":
                    pts = np.stack([along, np.full_like(along, 1.0), np.full_like(along, fixed + across)], 1)
                else:
                    pts = np.stack([np.full_like(along, fixed + across), np.full_like(along, 1.0), along], 1)
                inside = ((pts[:, None] >= lo[None] - 1e-9) & (pts[:, None] <= hi[None] + 1e-9)).all(-1)
                in_wall = (inside & is_wall[None]).any(1)
                in_door = np.zeros(len(pts), bool)
                for d in house.doors:
                    if d.axis == axis and abs((d.center[2] if axis == "x" else d.center[0]) - fixed) < 1e-6:
                        c = d.center[0] if axis == "x" else d.center[2]
                        in_door |= np.abs(along - c) < d.width / 2 - 1e-6
                assert in_wall[~in_door].all(), (room.room_id, axis, fixed, along[~in_door & ~in_wall][:3])
                assert not in_wall[in_door].any()


@pytest.mark.parametrize("text, expected", [
    ("[" * 100000 + "]" * 100000, "nested too deeply"),
    ('{"format_version": 1, "seed": NaN}', "NaN is not a number a house may hold"),
    ('{"format_version": 1, "wall_height": -Infinity}', "-Infinity is not a number a house may hold"),
], ids=["deeply-nested", "nan", "minus-infinity"])
def test_house_json_refuses_what_json_cannot_hold(text: str, expected: str) -> None:
    with pytest.raises(NavmemError) as info:
        House.from_json(text, source="h.json")
    assert str(info.value).startswith("h.json: ") and expected in str(info.value) and "\n" not in str(info.value)


def test_scene_seed_keeps_house_seeds_and_hashes_other_ids() -> None:
    import zlib

    from navmem.scene.house import scene_id_for_seed, scene_seed
    from navmem.scene.splits import split_of

    assert [scene_seed(scene_id_for_seed(s)) for s in (0, 7, 123456)] == [0, 7, 123456]
    assert scene_seed("mesh_kitchen") == zlib.crc32(b"mesh_kitchen")  # any backend's id gets a fixed key
    # a scene file keys on its name (and a floor plan's cell size), not on the folder it was read from
    assert scene_seed("/tmp/a/room.glb") == scene_seed("/mnt/b/room.glb") == scene_seed("room.glb") \
        == zlib.crc32(b"room.glb")
    assert scene_seed("/x/map.npy@0.05") == scene_seed("map.npy@0.05") != scene_seed("/x/map.npy@0.1")
    assert split_of("house_00004") == split_of(4) == "val_unseen" and split_of("house_00003") == "train"
    with pytest.raises(NavmemError, match="scene id must be a non-empty string"):
        scene_seed("")


def test_a_room_exactly_as_wide_as_a_free_item_needs_does_not_crash_the_generator() -> None:
    # house 272 has such a room: the interior minus the margins rounded to a hair below zero, and
    # rng.uniform(low, high) raised "high - low < 0"
    house = generate_house(272)
    assert house.objects
