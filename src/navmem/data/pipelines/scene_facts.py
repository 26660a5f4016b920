"""What a view shows of a house, in numbers the enrichment's claims are checked against.

Pixel counts of a semantic frame, a world point in the camera's frame, an object's footprint on the
floor and the gap between two, its vertical extent, how many of its pixels show its colour under the
renderer's Lambert shading, its size class within its category, and the doorway headers joining two
rooms. `navmem.data.pipelines.enrich` states claims from them; `navmem.data.pipelines.validate`
re-checks those claims.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from navmem.scene.categories import CATEGORIES, COLORS
from navmem.scene.house import SceneObject
from navmem.sim.base import AgentState, SceneGraph
from navmem.sim.camera import AMBIENT


def pixel_counts(semantic: np.ndarray) -> dict[int, int]:
    """Instance id -> pixel count in a semantic frame (-1, nothing hit, dropped)."""
    ids, counts = np.unique(semantic[semantic >= 0], return_counts=True)
    return {int(i): int(c) for i, c in zip(ids, counts)}


def camera_coords(state: AgentState, point: Sequence[float]) -> tuple[float, float]:
    """(rightward, ahead) metres of a world point in the agent's camera frame."""
    h = float(state.heading)
    dx, dz = float(point[0]) - float(state.position[0]), float(point[2]) - float(state.position[2])
    return dx * math.cos(h) - dz * math.sin(h), -dx * math.sin(h) - dz * math.cos(h)


def footprint(obj: SceneObject) -> np.ndarray:
    """The four floor corners (x, z) of an object's footprint, shape (4, 2)."""
    hx, hz = obj.size[0] / 2.0, obj.size[2] / 2.0
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    local = np.array([[-hx, -hz], [hx, -hz], [hx, hz], [-hx, hz]])
    return np.stack([obj.position[0] + c * local[:, 0] + s * local[:, 1],
                     obj.position[2] - s * local[:, 0] + c * local[:, 1]], axis=1)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def footprint_gap(a: SceneObject, b: SceneObject) -> float:
    """Least floor distance between two footprints (0 when they overlap), by separating axes and edges."""
    pa, pb = footprint(a), footprint(b)
    for poly in (pa, pb):
        for k in range(4):
            edge = poly[(k + 1) % 4] - poly[k]
            axis = np.array([-edge[1], edge[0]])
            ra, rb = pa @ axis, pb @ axis
            if ra.max() < rb.min() or rb.max() < ra.min():
                break
        else:
            continue
        break
    else:
        return 0.0  # no separating axis: they overlap
    return min(
        min(_segment_distance(p, q[k], q[(k + 1) % 4]) for p in ps for k in range(4))
        for ps, q in ((pa, pb), (pb, pa))
    )


def vertical_range(obj: SceneObject) -> tuple[float, float]:
    """(bottom, top) heights of an object's parts."""
    return (min(b.center[1] - b.half_extents[1] for b in obj.parts),
            max(b.center[1] + b.half_extents[1] for b in obj.parts))


def colour_pixels(rgb: np.ndarray, mask: np.ndarray, colour: str, tolerance: float = 0.04) -> int:
    """How many masked pixels show `colour` lit by some shade in [AMBIENT, 1] (the renderer's Lambert range)."""
    c = np.asarray(COLORS[colour], dtype=np.float64)
    p = rgb[mask].astype(np.float64) / 255.0
    if p.size == 0:
        return 0
    s = np.clip(p @ c / float(c @ c), AMBIENT, 1.0)
    return int((np.abs(p - s[:, None] * c[None, :]).max(axis=1) <= tolerance).sum())


def size_class(obj: SceneObject) -> str:
    """"large" / "small" when the volume lies in the top / bottom quarter of its category's range, else ""."""
    spec = CATEGORIES.get(obj.category)
    if spec is None:
        return ""
    lo, hi = math.prod(spec.size_min), math.prod(spec.size_max)
    if hi - lo < 1e-9:
        return ""
    f = (math.prod(obj.size) - lo) / (hi - lo)
    return "large" if f >= 0.75 else "small" if f <= 0.25 else ""


def doorway_header(house: SceneGraph, room_a: int, room_b: int) -> list[int]:
    """Instance ids of the "door" headers over doorways joining rooms a and b."""
    ids = []
    for door in house.doors:
        if {door.room_a, door.room_b} != {room_a, room_b}:
            continue
        for obj in house.objects:
            if obj.category == "door" and math.hypot(obj.position[0] - door.center[0], obj.position[2] - door.center[2]) < 0.05:
                ids.append(obj.instance_id)
    return ids
