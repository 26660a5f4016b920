"""Seeded procedural houses: a floor plan (`layout`) furnished room by room (`furnishing`).

`generate_house(seed)` is a pure function of its arguments: one `numpy.random.default_rng(seed)`
drives every choice in a fixed order, so the same seed gives the same House in any process.

Furniture never overlaps (footprints keep CLEARANCE apart, tested with separating axes), stays out
of the zones in front of doorways, and every placement is checked with a coarse occupancy grid
(`walkable.RoomGrid`): a candidate that would disconnect the doorways, cut off a pocket of the
room or leave an object out of reach is moved, and dropped after MAX_TRIES positions.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from navmem.errors import NavmemError
from navmem.scene.categories import COLORS, CategorySpec, build_parts, category, rotate_local
from navmem.scene.house import Box, House, Room, SceneObject
from navmem.scene.layout import WALL_PAINTS, WALL_THICKNESS, Plan, make_plan, structure
from navmem.scene.furnishing import FURNISHING, Entry
from navmem.scene.walkable import RoomGrid

GENERATOR_VERSION = 2  # 2: wall boxes no longer overlap at junctions
ROOMS_RANGE = (4, 12)
CLEARANCE = 0.05  # minimum gap between two furniture footprints
WALL_GAP = 0.02  # between a wall and the back of the furniture against it
FREE_MARGIN = 0.6  # free-standing furniture keeps this far from walls so one can walk around it
DOOR_ZONE_DEPTH = 0.75  # kept clear in front of every doorway, on both sides
DOOR_ZONE_SIDE = 0.1  # ... and this much wider than the opening on each side
MAX_TRIES = 30
POCKET = 0.45  # a gap narrower than this beside wall furniture is closed (the agent is 0.36 m wide)

Rect = tuple[float, float, float, float, float]  # footprint: centre x, centre z, half width, half depth, yaw


@dataclass
class _Item:
    """An object being placed: enough to test overlaps and to become a SceneObject."""

    spec: CategorySpec
    size: tuple[float, float, float]
    x: float
    z: float
    base_y: float
    yaw: float
    side: int  # wall index (0: z-min, 1: z-max, 2: x-min, 3: x-max) or -1
    parts: tuple[Box, ...] = ()
    slots: list[tuple[float, float]] = field(default_factory=list)  # used spans of the top, host frame x

    @property
    def rect(self) -> Rect:
        """The footprint as (centre x, centre z, half width, half depth, yaw)."""
        return (self.x, self.z, self.size[0] / 2, self.size[2] / 2, self.yaw)


def generate_house(seed: int, num_rooms: int | None = None) -> House:
    """A furnished single-floor house; `num_rooms` in 4..12, or None to draw it from the seed."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise NavmemError(f"house seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    drawn = int(rng.integers(ROOMS_RANGE[0], ROOMS_RANGE[1] + 1))  # drawn even when given: same stream after
    requested = None if num_rooms is None else int(num_rooms)
    if num_rooms is None:
        num_rooms = drawn
    elif isinstance(num_rooms, bool) or not isinstance(num_rooms, (int, np.integer)) or not (
            ROOMS_RANGE[0] <= num_rooms <= ROOMS_RANGE[1]):
        raise NavmemError(f"num_rooms must be an integer in {ROOMS_RANGE[0]}..{ROOMS_RANGE[1]}, got {num_rooms!r}")
    num_rooms = int(num_rooms)
    plan = make_plan(rng, num_rooms)
    wall_height = round(float(rng.uniform(2.6, 2.8)), 2)
    wall_color = str(rng.choice(WALL_PAINTS))
    objects = structure(plan, wall_height, wall_color, first_id=1)
    for room in plan.rooms:
        for item in _furnish(rng, plan, room):
            color = str(rng.choice(item.spec.colors))
            material = str(rng.choice(item.spec.materials))
            parts = build_parts(item.spec.name, item.size, (item.x, item.base_y, item.z), item.yaw, COLORS[color])
            objects.append(SceneObject(len(objects) + 1, item.spec.name, color, material, room.room_id,
                                       (item.x, 0.0, item.z), item.yaw, item.size, parts))
    generator = {
        "name": "navmem.scene.generate", "version": GENERATOR_VERSION, "seed": int(seed),
        "num_rooms": num_rooms, "num_rooms_requested": requested,
        "wall_height": wall_height, "wall_thickness": WALL_THICKNESS, "wall_color": wall_color,
        "clearance": CLEARANCE, "free_margin": FREE_MARGIN, "door_zone_depth": DOOR_ZONE_DEPTH,
    }
    return House(int(seed), plan.rooms, plan.doors, tuple(objects), wall_height, plan.bounds, generator)


# ---------------------------------------------------------------- geometry


def rect_corners(r: Rect, grow: float = 0.0) -> np.ndarray:
    """The four floor corners (x, z) of a footprint, grown by `grow` on every side."""
    x, z, hw, hd, yaw = r
    out = []
    for sx, sz in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        ox, oz = rotate_local(sx * (hw + grow), sz * (hd + grow), yaw)
        out.append((x + ox, z + oz))
    return np.array(out)


def rects_overlap(a: Rect, b: Rect, grow: float = 0.0) -> bool:
    """Separating-axis test of two oriented rectangles (a grown by `grow`); touching is not overlap."""
    ca, cb = rect_corners(a, grow), rect_corners(b)
    for yaw in (a[4], b[4]):
        for axis in (rotate_local(1.0, 0.0, yaw), rotate_local(0.0, 1.0, yaw)):
            pa, pb = ca @ np.array(axis), cb @ np.array(axis)
            if pa.max() <= pb.min() + 1e-9 or pb.max() <= pa.min() + 1e-9:
                return False
    return True


def _interior(room: Room) -> tuple[float, float, float, float]:
    x0, z0, x1, z1 = room.bounds
    t = WALL_THICKNESS / 2
    return x0 + t, z0 + t, x1 - t, z1 - t


def _inside(r: Rect, box: tuple[float, float, float, float], margin: float = 0.0) -> bool:
    c = rect_corners(r)
    return bool((c[:, 0] >= box[0] + margin - 1e-9).all() and (c[:, 0] <= box[2] - margin + 1e-9).all()
                and (c[:, 1] >= box[1] + margin - 1e-9).all() and (c[:, 1] <= box[3] - margin + 1e-9).all())


_SIDE_YAW = (0.0, math.pi, math.pi / 2, -math.pi / 2)  # yaw that makes the front face into the room


def _wall_pose(room: Room, side: int, u: float, depth: float, gap: float = WALL_GAP) -> tuple[float, float, float]:
    """Centre (x, z) and yaw of an object of `depth` backed against wall `side` at position u along it."""
    ix0, iz0, ix1, iz1 = _interior(room)
    off = depth / 2 + gap
    x, z = ((u, iz0 + off), (u, iz1 - off), (ix0 + off, u), (ix1 - off, u))[side]
    return x, z, _SIDE_YAW[side]


def _wall_span(room: Room, side: int) -> tuple[float, float]:
    ix0, iz0, ix1, iz1 = _interior(room)
    return (ix0, ix1) if side < 2 else (iz0, iz1)


# ---------------------------------------------------------------- furnishing


def _door_geometry(plan: Plan, room: Room) -> tuple[list[tuple[str, float, float, float]], list[Rect], list[tuple[int, float, float]]]:
    """This room's doorway openings, the zones kept clear before them, and (side, lo, hi) per doorway."""
    gaps, zones, spans = [], [], []
    x0, z0, x1, z1 = room.bounds
    for d in plan.doors:
        if room.room_id not in (d.room_a, d.room_b):
            continue
        if d.axis == "x":
            fixed, c = d.center[2], d.center[0]
            side = 0 if abs(fixed - z0) < 1e-6 else 1
            zc = fixed + (DOOR_ZONE_DEPTH / 2 if side == 0 else -DOOR_ZONE_DEPTH / 2)
            zones.append((c, zc, d.width / 2 + DOOR_ZONE_SIDE, DOOR_ZONE_DEPTH / 2, 0.0))
        else:
            fixed, c = d.center[0], d.center[2]
            side = 2 if abs(fixed - x0) < 1e-6 else 3
            xc = fixed + (DOOR_ZONE_DEPTH / 2 if side == 2 else -DOOR_ZONE_DEPTH / 2)
            zones.append((xc, c, DOOR_ZONE_DEPTH / 2, d.width / 2 + DOOR_ZONE_SIDE, 0.0))
        gaps.append((d.axis, fixed, c - d.width / 2, c + d.width / 2))
        spans.append((side, c - d.width / 2, c + d.width / 2))
    return gaps, zones, spans


def _draw_size(rng: np.random.Generator, spec: CategorySpec) -> tuple[float, float, float]:
    lo, hi = np.array(spec.size_min), np.array(spec.size_max)
    return tuple(float(v) for v in np.round(lo + (hi - lo) * rng.random(3), 2))  # type: ignore[return-value]


def _furnish(rng: np.random.Generator, plan: Plan, room: Room) -> list[_Item]:
    """Furnish the room from its list; returns the items that found a valid spot, in placement order."""
    gaps, zones, door_spans = _door_geometry(plan, room)
    grid = RoomGrid.build(room, gaps)
    floor: list[_Item] = []
    mounted: list[_Item] = []
    placed: list[_Item] = []

    def floor_ok(item: _Item, margin: float) -> bool:
        """Inside the room (with margin), clear of doorways and furniture, and the room stays walkable."""
        r = item.rect
        if not _inside(r, _interior(room), margin):
            return False
        if any(rects_overlap(r, z) for z in zones) or any(rects_overlap(r, o.rect, CLEARANCE) for o in floor):
            return False
        item.parts = build_parts(item.spec.name, item.size, (item.x, 0.0, item.z), item.yaw, (0.5, 0.5, 0.5))
        return grid.check([o.parts for o in floor] + [item.parts])

    def mounted_ok(item: _Item) -> bool:
        """On a free stretch of wall: not over a doorway, another hung object or tall furniture."""
        lo_u = (item.x if item.side < 2 else item.z) - item.size[0] / 2
        hi_u = lo_u + item.size[0]
        span = _wall_span(room, item.side)
        if lo_u < span[0] + 0.05 or hi_u > span[1] - 0.05:
            return False
        if any(s == item.side and lo_u < b + 0.15 and hi_u > a - 0.15 for s, a, b in door_spans):
            return False
        for o in mounted:
            if o.side == item.side and lo_u < (o.x if o.side < 2 else o.z) + o.size[0] / 2 + 0.1 \
                    and hi_u > (o.x if o.side < 2 else o.z) - o.size[0] / 2 - 0.1 \
                    and item.base_y < o.base_y + o.size[1] + 0.1 and o.base_y < item.base_y + item.size[1] + 0.1:
                return False
        return not any(o.size[1] > item.base_y - 0.05 and rects_overlap(item.rect, o.rect, CLEARANCE) for o in floor)

    for entry in FURNISHING[room.kind]:
        spec = category(entry.category)
        if rng.random() >= entry.prob:
            continue
        count = int(rng.integers(entry.lo, entry.hi + 1))
        hosts = [o for o in placed if o.spec.name == entry.host] if entry.host else []
        if entry.host and not hosts:
            continue
        slot_order = list(rng.permutation(64))  # "around": which table side/seat to try first
        for k in range(count):
            size = _draw_size(rng, spec)
            host = hosts[int(rng.integers(len(hosts)))] if hosts else None
            item = _place(rng, room, spec, size, entry, host, k, slot_order, floor_ok, mounted_ok)
            if item is None and entry.prob >= 1.0 and not entry.relation and spec.placement in ("wall", "free"):
                # the room's key piece (a bed, a sofa): search every pose on a grid, at the smallest size
                item = _search(rng, room, spec, floor_ok)
            if item is None:
                continue
            placed.append(item)
            if spec.placement == "on_wall":
                mounted.append(item)
            elif spec.placement != "on_surface":
                floor.append(item)
    return placed


def _place(rng: np.random.Generator, room: Room, spec: CategorySpec, size: tuple[float, float, float],
           entry: Entry, host: _Item | None, k: int, slot_order: list[int], floor_ok: Callable[[_Item, float], bool],
           mounted_ok: Callable[[_Item], bool], tries: int = MAX_TRIES) -> _Item | None:
    """Try up to `tries` poses for one instance; None if none fits."""
    w, h, d = size
    if spec.placement == "on_surface":
        return _place_on(rng, spec, size, host) if host is not None else None
    if spec.placement == "on_wall":
        for _ in range(tries):
            side = host.side if (host is not None and entry.relation == "above") else int(rng.integers(4))
            lo, hi = _wall_span(room, side)
            if hi - lo < w + 0.1:
                continue
            if host is not None and entry.relation == "above":
                u = (host.x if side < 2 else host.z) + float(rng.uniform(-0.05, 0.05))
            else:
                u = float(rng.uniform(lo + w / 2, hi - w / 2))
            x, z, yaw = _wall_pose(room, side, u, d, gap=0.0)
            base = round(float(rng.uniform(*spec.mount_height)), 2)
            item = _Item(spec, size, x, z, base, yaw, side)
            if mounted_ok(item):
                return item
        return None
    for attempt in range(tries):
        item = _floor_candidate(rng, room, spec, size, entry, host, k, slot_order, attempt)
        if item is None:
            continue
        margin = FREE_MARGIN if (spec.placement == "free" and not entry.relation) else 0.0
        if floor_ok(item, margin):
            return item
    return None


def _floor_candidate(rng: np.random.Generator, room: Room, spec: CategorySpec, size: tuple[float, float, float],
                     entry: Entry, host: _Item | None, k: int, slot_order: list[int], attempt: int) -> _Item | None:
    """One candidate pose for a floor-standing object, by relation to its host or by its placement."""
    w, h, d = size
    rel = entry.relation if host is not None else ""
    if rel == "front":
        fx, fz = rotate_local(0.0, 1.0, host.yaw)
        dist = host.size[2] / 2 + entry.gap + d / 2
        lateral = float(rng.uniform(-0.5, 0.5)) * max(0.0, host.size[0] - w)
        lx, lz = rotate_local(lateral, 0.0, host.yaw)
        yaw = host.yaw if spec.name in ("coffee table",) else host.yaw + math.pi
        return _Item(spec, size, host.x + fx * dist + lx, host.z + fz * dist + lz, 0.0, _wrap(yaw), -1)
    if rel == "around":
        seats = []
        per_side = max(1, int(host.size[0] // 0.6))
        for sgn in (1, -1):  # long sides of the table, local +z / -z
            for i in range(per_side):
                lx = (i + 0.5) * host.size[0] / per_side - host.size[0] / 2
                seats.append((lx, sgn * (host.size[2] / 2 + entry.gap + d / 2), math.pi if sgn > 0 else 0.0))
        for sgn in (1, -1):  # the ends
            seats.append((sgn * (host.size[0] / 2 + entry.gap + d / 2), 0.0, -math.pi / 2 if sgn > 0 else math.pi / 2))
        order = [i for i in slot_order if i < len(seats)]
        idx = order[(k + attempt) % len(order)]
        if attempt >= len(seats):
            return None
        lx, lz, local_yaw = seats[idx]
        ox, oz = rotate_local(lx, lz, host.yaw)
        return _Item(spec, size, host.x + ox, host.z + oz, 0.0, _wrap(host.yaw + local_yaw), -1)
    if rel in ("beside", "opposite") and host.side >= 0 and attempt < MAX_TRIES // 2:
        if rel == "beside":
            side = host.side
            sgn = 1 if rng.random() < 0.5 else -1
            u = (host.x if side < 2 else host.z) + sgn * (host.size[0] / 2 + entry.gap + w / 2)
        else:
            side = (1, 0, 3, 2)[host.side]
            u = (host.x if side < 2 else host.z) + float(rng.uniform(-0.3, 0.3))
        x, z, yaw = _wall_pose(room, side, u, d)
        return _Item(spec, size, x, z, 0.0, yaw, side)
    if spec.placement == "free":
        ix0, iz0, ix1, iz1 = _interior(room)
        m = FREE_MARGIN + max(w, d) / 2
        # the second test catches a room exactly 2m wide, where rounding can still leave high < low
        if ix1 - ix0 < 2 * m or iz1 - iz0 < 2 * m or ix1 - m < ix0 + m or iz1 - m < iz0 + m:
            return None
        x, z = float(rng.uniform(ix0 + m, ix1 - m)), float(rng.uniform(iz0 + m, iz1 - m))
        if spec.name == "armchair":  # face the middle of the room
            cx, cz = (ix0 + ix1) / 2, (iz0 + iz1) / 2
            yaw = round(math.atan2(cx - x, cz - z), 4)  # front (sin yaw, cos yaw) points at the centre
        else:
            yaw = _SIDE_YAW[int(rng.integers(4))]
        return _Item(spec, size, x, z, 0.0, yaw, -1)
    # against a wall, the longer walls more often
    spans = [_wall_span(room, s) for s in range(4)]
    lengths = np.array([b - a for a, b in spans])
    side = int(rng.choice(4, p=lengths / lengths.sum()))
    lo, hi = spans[side]
    if hi - lo < w:
        return None
    corner = spec.name in ("plant", "lamp", "trash can", "coat rack", "umbrella stand", "laundry basket", "speaker")
    if rng.random() < (0.6 if corner else 0.3):  # into a corner
        u = lo + w / 2 + WALL_GAP if rng.random() < 0.5 else hi - w / 2 - WALL_GAP
    else:
        u = float(rng.uniform(lo + w / 2, hi - w / 2))
        # a gap to the side wall too narrow to walk into would be a dead pocket: close it
        if u - w / 2 - lo < POCKET:
            u = lo + w / 2 + WALL_GAP
        elif hi - u - w / 2 < POCKET:
            u = hi - w / 2 - WALL_GAP
    x, z, yaw = _wall_pose(room, side, u, d)
    return _Item(spec, size, x, z, 0.0, yaw, side)


def _search(rng: np.random.Generator, room: Room, spec: CategorySpec, floor_ok: Callable[[_Item, float], bool],
            step: float = 0.1, max_checks: int = 600) -> _Item | None:
    """Poses on a `step` grid (every wall position, or every free spot and yaw) in a seeded order."""
    w, h, d = spec.size_min
    cands: list[tuple[float, float, float, int]] = []
    if spec.placement == "wall":
        for side in range(4):
            lo, hi = _wall_span(room, side)
            if hi - lo < w + 2 * WALL_GAP:
                continue
            for u in [*np.arange(lo + w / 2 + WALL_GAP, hi - w / 2, step), hi - w / 2 - WALL_GAP]:
                cands.append((*_wall_pose(room, side, float(u), d), side))
    else:
        ix0, iz0, ix1, iz1 = _interior(room)
        for yaw in _SIDE_YAW[:3:2]:  # footprints at 0 and 90 degrees; the front does not matter here
            hw, hd = (w / 2, d / 2) if yaw == 0.0 else (d / 2, w / 2)
            for x in np.arange(ix0 + hw + 0.4, ix1 - hw - 0.4 + 1e-9, step):
                for z in np.arange(iz0 + hd + 0.4, iz1 - hd - 0.4 + 1e-9, step):
                    cands.append((float(x), float(z), yaw, -1))
    for i in rng.permutation(len(cands))[:max_checks]:
        x, z, yaw, side = cands[int(i)]
        item = _Item(spec, spec.size_min, round(x, 4), round(z, 4), 0.0, yaw, side)
        if floor_ok(item, 0.4 if side < 0 else 0.0):
            return item
    return None


def _place_on(rng: np.random.Generator, spec: CategorySpec, size: tuple[float, float, float], host: _Item) -> _Item | None:
    """Stand an object on its host's top, in a span of the top no other object uses."""
    hw, hh, hd = host.size
    w, h, d = size
    w, d = min(w, hw - 0.06), min(d, hd - 0.04)
    if w < spec.size_min[0] * 0.8 or d < spec.size_min[2] * 0.8:
        return None
    for _ in range(MAX_TRIES):
        lx = float(rng.uniform(-hw / 2 + 0.03 + w / 2, hw / 2 - 0.03 - w / 2))
        if all(lx + w / 2 + 0.03 <= a or lx - w / 2 - 0.03 >= b for a, b in host.slots):
            break
    else:
        return None
    host.slots.append((lx - w / 2, lx + w / 2))
    # screens stand at the back of the top, facing the front; everything else anywhere on it
    back = spec.name in ("tv", "monitor", "microwave", "printer", "table lamp")
    lz = -(hd / 2 - d / 2 - 0.02) if back else float(rng.uniform(-(hd - d) / 2 + 0.02, (hd - d) / 2 - 0.02))
    ox, oz = rotate_local(lx, lz, host.yaw)
    return _Item(spec, (round(w, 2), h, round(d, 2)), host.x + ox, host.z + oz, host.size[1], host.yaw, -1)


def _wrap(a: float) -> float:
    """Angle in (-pi, pi]."""
    a = math.atan2(math.sin(a), math.cos(a))
    return round(a, 6)
