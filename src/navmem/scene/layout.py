"""Floor plans: rooms by recursive subdivision, room kinds, doorways, and the structural boxes.

A plan is a rectangle cut (guillotine style) into `n` axis-aligned rooms. Two rooms that share
enough wall to hold a doorway are adjacent; a random spanning tree of that adjacency gets doors
(so every room is reachable), plus a few extra doors to make loops. Walls are 0.1 m thick boxes
centred on the room boundaries, with gaps at doorways and a header box above each opening.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navmem.scene.categories import COLORS
from navmem.scene.house import Box, Door, Room, SceneObject

WALL_THICKNESS = 0.1
DOOR_HEIGHT = 2.1
DOOR_WIDTH = (0.9, 1.2)
MIN_ROOM_SIDE = 2.5
DOOR_END_MARGIN = 0.3  # keep a doorway this far from the ends of a shared wall (corners, T-junctions)
GRID = 0.05  # room boundaries snap to this, so they line up with a 5 cm navigation grid

Rect = tuple[float, float, float, float]

FLOOR_LOOK: dict[str, tuple[str, str]] = {  # kind -> (colour name, material)
    "living room": ("light brown", "oak"),
    "kitchen": ("light grey", "tile"),
    "bedroom": ("brown", "wood"),
    "bathroom": ("white", "tile"),
    "dining room": ("light brown", "wood"),
    "office": ("dark brown", "walnut"),
    "hallway": ("terracotta", "tile"),
}
WALL_PAINTS = ("white", "cream", "light grey", "beige", "sage", "light blue")


@dataclass(frozen=True)
class Plan:
    """Rooms (with kinds) and doorways of one house, before any boxes exist."""

    rooms: tuple[Room, ...]
    doors: tuple[Door, ...]
    bounds: Rect


def _snap(v: float) -> float:
    return round(round(v / GRID) * GRID, 4)


def subdivide(rng: np.random.Generator, num_rooms: int) -> tuple[list[Rect], Rect]:
    """Cut a seeded house rectangle into `num_rooms` rooms, every side at least MIN_ROOM_SIDE."""
    for _ in range(100):
        area = num_rooms * rng.uniform(11.0, 17.0)
        aspect = rng.uniform(1.0, 1.6)
        width, depth = _snap(math.sqrt(area * aspect)), _snap(math.sqrt(area / aspect))
        rects: list[Rect] = [(0.0, 0.0, width, depth)]
        while len(rects) < num_rooms:
            splittable = [i for i, r in enumerate(rects) if max(r[2] - r[0], r[3] - r[1]) >= 2 * MIN_ROOM_SIDE]
            if not splittable:
                break
            # Split big rooms more often but not always the biggest: some houses keep a large living room.
            areas = np.array([(rects[i][2] - rects[i][0]) * (rects[i][3] - rects[i][1]) for i in splittable])
            i = splittable[int(rng.choice(len(splittable), p=areas / areas.sum()))]
            x0, z0, x1, z1 = rects.pop(i)
            along_x = (x1 - x0) >= (z1 - z0)
            lo, hi = (x0, x1) if along_x else (z0, z1)
            cut = _snap(lo + (hi - lo) * rng.uniform(0.35, 0.65))
            cut = min(max(cut, _snap(lo + MIN_ROOM_SIDE)), _snap(hi - MIN_ROOM_SIDE))
            if along_x:
                rects += [(x0, z0, cut, z1), (cut, z0, x1, z1)]
            else:
                rects += [(x0, z0, x1, cut), (x0, cut, x1, z1)]
        if len(rects) == num_rooms and _connected(rects):
            return rects, (0.0, 0.0, width, depth)
    raise RuntimeError(f"could not subdivide a house into {num_rooms} rooms")  # never seen; a bug if raised


def shared_wall(a: Rect, b: Rect) -> tuple[str, float, float, float] | None:
    """The segment two rooms share: (axis it runs along, fixed coordinate, start, end), or None."""
    eps = 1e-6
    for fixed_a, fixed_b, lo, hi, axis in (
        (a[2], b[0], max(a[1], b[1]), min(a[3], b[3]), "z"),
        (a[0], b[2], max(a[1], b[1]), min(a[3], b[3]), "z"),
        (a[3], b[1], max(a[0], b[0]), min(a[2], b[2]), "x"),
        (a[1], b[3], max(a[0], b[0]), min(a[2], b[2]), "x"),
    ):
        if abs(fixed_a - fixed_b) < eps and hi - lo > eps:
            return axis, fixed_a, lo, hi
    return None


def _door_capable(a: Rect, b: Rect) -> tuple[str, float, float, float] | None:
    seg = shared_wall(a, b)
    if seg is None or seg[3] - seg[2] < DOOR_WIDTH[0] + 2 * DOOR_END_MARGIN:
        return None
    return seg


def _connected(rects: list[Rect]) -> bool:
    seen, todo = {0}, [0]
    while todo:
        i = todo.pop()
        for j in range(len(rects)):
            if j not in seen and _door_capable(rects[i], rects[j]) is not None:
                seen.add(j)
                todo.append(j)
    return len(seen) == len(rects)


def assign_kinds(rng: np.random.Generator, rects: list[Rect]) -> list[str]:
    """Room kinds: the largest is the living room, the smallest bathrooms, the most elongated a hallway."""
    n = len(rects)
    extras = [str(k) for k in rng.permutation(["dining room", "office", "bedroom", "hallway"])]
    extras += ["bathroom", "bedroom", "office", "dining room"]
    kinds_needed = ["living room", "kitchen", "bedroom", "bathroom"] + extras[: n - 4]
    area = [(r[2] - r[0]) * (r[3] - r[1]) for r in rects]
    order = sorted(range(n), key=lambda i: area[i])
    kinds: list[str | None] = [None] * n
    kinds[order[-1]] = "living room"
    free = [i for i in order if kinds[i] is None]
    for _ in range(kinds_needed.count("bathroom")):
        kinds[free.pop(0)] = "bathroom"
    if "hallway" in kinds_needed:
        aspect = {i: max(rects[i][2] - rects[i][0], rects[i][3] - rects[i][1]) / min(rects[i][2] - rects[i][0], rects[i][3] - rects[i][1]) for i in free}
        h = max(free, key=lambda i: aspect[i])
        kinds[h] = "hallway"
        free.remove(h)
    rest = [k for k in kinds_needed if k not in ("living room", "hallway", "bathroom")]
    for i, k in zip([free[j] for j in rng.permutation(len(free))], rest):
        kinds[i] = k
    return [str(k) for k in kinds]


def make_plan(rng: np.random.Generator, num_rooms: int) -> Plan:
    """Rooms, kinds and doorways: a spanning tree of the adjacency plus a few extra doors."""
    rects, bounds = subdivide(rng, num_rooms)
    kinds = assign_kinds(rng, rects)
    rooms = tuple(Room(i, kinds[i], rects[i]) for i in range(num_rooms))
    edges = [(i, j) for i in range(num_rooms) for j in range(i + 1, num_rooms) if _door_capable(rects[i], rects[j])]
    # Kruskal over shuffled edges, edges into bathrooms last, so bathrooms tend to have one door.
    noise = rng.random(len(edges))
    key = [sum(kinds[k] == "bathroom" for k in e) + noise[m] for m, e in enumerate(edges)]
    parent = list(range(num_rooms))

    def find(i: int) -> int:
        """Union-find root, with path halving."""
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    chosen, others = [], []
    for m in np.argsort(key, kind="stable"):
        i, j = edges[int(m)]
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[ri] = rj
            chosen.append((i, j))
        else:
            others.append((i, j))
    extra_budget = max(1, num_rooms // 3)
    for i, j in others:
        if extra_budget and "bathroom" not in (kinds[i], kinds[j]) and rng.random() < 0.35:
            chosen.append((i, j))
            extra_budget -= 1
    doors = []
    for i, j in sorted(chosen):
        axis, fixed, lo, hi = _door_capable(rects[i], rects[j])  # type: ignore[misc]
        width = round(float(rng.uniform(DOOR_WIDTH[0], min(DOOR_WIDTH[1], hi - lo - 2 * DOOR_END_MARGIN))), 2)
        c = _snap(rng.uniform(lo + DOOR_END_MARGIN + width / 2, hi - DOOR_END_MARGIN - width / 2))
        c = min(max(c, lo + DOOR_END_MARGIN + width / 2), hi - DOOR_END_MARGIN - width / 2)
        center = (c, 0.0, fixed) if axis == "x" else (fixed, 0.0, c)
        doors.append(Door(i, j, center, width, axis))
    return Plan(rooms, tuple(doors), bounds)


def _wall_lines(plan: Plan) -> dict[tuple[str, float], list[tuple[float, float, int]]]:
    """(axis, fixed coordinate) -> room edges on that line as (start, end, room id)."""
    lines: dict[tuple[str, float], list[tuple[float, float, int]]] = {}
    for r in plan.rooms:
        x0, z0, x1, z1 = r.bounds
        for key, lo, hi in ((("z", x0), z0, z1), (("z", x1), z0, z1), (("x", z0), x0, x1), (("x", z1), x0, x1)):
            lines.setdefault((key[0], round(key[1], 4)), []).append((lo, hi, r.room_id))
    return lines


def _wall_pieces(plan: Plan) -> dict[tuple[str, float], list[list]]:
    """(axis, fixed) -> the line's pieces [start, end, room ids, in a doorway] between centre-line cuts.

    A line is cut wherever a room edge or a doorway begins or ends; neighbouring stretches with the
    same rooms and the same doorway state merge into one piece.
    """
    out: dict[tuple[str, float], list[list]] = {}
    for (axis, fixed), edges in sorted(_wall_lines(plan).items()):
        doors = [d for d in plan.doors if d.axis == axis and abs((d.center[2] if axis == "x" else d.center[0]) - fixed) < 1e-6]
        gaps = sorted(((d.center[0] if axis == "x" else d.center[2]) - d.width / 2,
                       (d.center[0] if axis == "x" else d.center[2]) + d.width / 2) for d in doors)
        cuts = sorted({v for lo, hi, _ in edges for v in (lo, hi)} | {v for g in gaps for v in g})
        pieces: list[list] = []
        for a, b in zip(cuts, cuts[1:]):
            mid = (a + b) / 2
            ids = frozenset(rid for lo, hi, rid in edges if lo < mid < hi)
            if not ids:
                continue
            gap = any(g0 < mid < g1 for g0, g1 in gaps)
            if pieces and pieces[-1][1] == a and pieces[-1][2] == ids and pieces[-1][3] == gap:
                pieces[-1][1] = b
            else:
                pieces.append([a, b, ids, gap])
        out[(axis, fixed)] = pieces
    return out


def _end_offset(lines: dict[tuple[str, float], list[list]], axis: str, fixed: float, v: float,
                continues: bool, t: float) -> float:
    """How far a solid wall piece ending at `v` on line (axis, fixed) reaches past `v` (or stops short).

    Walls are boxes of thickness 2t around the room edges, so where lines meet, the t x t square
    around the junction must belong to exactly one box: two coplanar overlapping faces z-fight
    (the renderers then disagree on which wall id a pixel shows). The wall that passes through a
    junction owns its square; where both pass through (a crossing) or both end (a corner), the line
    running along x owns it. A piece that does not own the square stops at the owner's face (-t);
    an owning piece that ends there reaches across it (+t); a free end reaches +t as before.
    """
    other = "z" if axis == "x" else "x"
    solid = [(a, b) for a, b, _, gap in lines.get((other, round(v, 4)), []) if not gap]
    below = any(a < fixed - 1e-9 <= b for a, b in solid)
    above = any(a <= fixed + 1e-9 < b for a, b in solid)
    if not (below or above):
        return 0.0 if continues else t
    perp_through = below and above
    if continues == perp_through:  # a crossing or a corner: the x line owns the square
        if axis == "x":
            return 0.0 if continues else t
        return -t
    return 0.0 if continues else -t  # a T: the through line owns the square


def structure(plan: Plan, wall_height: float, wall_color: str, first_id: int) -> list[SceneObject]:
    """Walls (with doorway gaps), door headers, one floor and one ceiling box per room.

    Wall boxes never overlap (see `_end_offset`), so no two of them share a visible face.
    """
    objs: list[SceneObject] = []
    t = WALL_THICKNESS / 2
    paint = COLORS[wall_color]

    def add(category: str, color: str, material: str, room: int, x0: float, y0: float, z0: float,
            x1: float, y1: float, z1: float, rgb: tuple[float, float, float]) -> None:
        """Append a one-box structural object spanning the given min and max corners."""
        c = ((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2)
        half = ((x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2)
        objs.append(SceneObject(first_id + len(objs), category, color, material, room, (c[0], 0.0, c[2]), 0.0,
                                (x1 - x0, y1 - y0, z1 - z0), (Box(c, half, 0.0, rgb),)))

    lines = _wall_pieces(plan)
    for (axis, fixed), pieces in lines.items():
        for k, (a, b, ids, gap) in enumerate(pieces):
            room = next(iter(ids)) if len(ids) == 1 else -1
            if gap:  # the header over the opening
                lo, hi, y0, cat, col, mat, rgb = a, b, DOOR_HEIGHT, "door", "brown", "wood", COLORS["brown"]
            else:
                # a neighbouring piece on the same line (another doorway or wall) takes over at a cut
                before = k > 0 and pieces[k - 1][1] == a
                after = k + 1 < len(pieces) and pieces[k + 1][0] == b
                at_gap_lo = before and pieces[k - 1][3]
                at_gap_hi = after and pieces[k + 1][3]
                lo = a if at_gap_lo else a - _end_offset(lines, axis, fixed, a, before, t)
                hi = b if at_gap_hi else b + _end_offset(lines, axis, fixed, b, after, t)
                y0, cat, col, mat, rgb = 0.0, "wall", wall_color, "plaster", paint
                if hi - lo < 1e-6:  # a stub wholly inside the walls it meets: nothing left to add
                    continue
            if axis == "x":
                add(cat, col, mat, room, lo, y0, fixed - t, hi, wall_height, fixed + t, rgb)
            else:
                add(cat, col, mat, room, fixed - t, y0, lo, fixed + t, wall_height, hi, rgb)
    for r in plan.rooms:
        x0, z0, x1, z1 = r.bounds
        col, mat = FLOOR_LOOK[r.kind]
        add("floor", col, mat, r.room_id, x0, -0.05, z0, x1, 0.0, z1, COLORS[col])
        add("ceiling", "white", "plaster", r.room_id, x0, wall_height, z0, x1, wall_height + 0.05, z1, COLORS["white"])
    return objs
