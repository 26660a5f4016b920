"""Navigation grids of a mesh scene, one per floor, from a height field of its upward surfaces.

`walkable_floors(scene, ...)` builds one navigation grid per floor from a height field: at every cell
centre, the heights of the upward-facing surfaces (slope under ``max_slope``) above it; a surface is
standable where nothing else lies between ``max_climb`` and ``agent_height`` above it; neighbouring
cells more than ``max_climb`` apart in height are a ledge, not a step; standable cells farther than
``agent_radius`` from every unstandable one are navigable. Floors are the standable heights grouped
at least ``agent_height`` apart. A surface inside a closed solid taller than the agent (the first
surface above it faces up, within ``max_solid_height``) is not standable: a wardrobe's footprint.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from navmem.errors import NavmemError
from navmem.scene.mesh import MeshScene
from navmem.sim.navgrid import NavGrid


def surface_heights(scene: MeshScene, cell: float, origin: tuple[float, float], shape: tuple[int, int]):
    """Per cell centre, every triangle's height above it: (cell row, cell col, height, upward) arrays."""
    rows_out, cols_out, heights, upward = [], [], [], []
    ox, oz = origin
    for k, tri in enumerate(scene.triangles.astype(np.float64)):
        (x0, _, z0), (x1, _, z1), (x2, _, z2) = tri
        det = (z1 - z2) * (x0 - x2) + (x2 - x1) * (z0 - z2)
        if abs(det) < 1e-12:
            continue  # vertical (or degenerate) in plan: it covers no cell centre
        c0 = max(0, int(math.floor((min(x0, x1, x2) - ox) / cell - 0.5)) + 1)
        c1 = min(shape[1] - 1, int(math.floor((max(x0, x1, x2) - ox) / cell - 0.5)))
        r0 = max(0, int(math.floor((min(z0, z1, z2) - oz) / cell - 0.5)) + 1)
        r1 = min(shape[0] - 1, int(math.floor((max(z0, z1, z2) - oz) / cell - 0.5)))
        if c1 < c0 or r1 < r0:
            continue
        cc, rr = np.meshgrid(np.arange(c0, c1 + 1), np.arange(r0, r1 + 1))
        px, pz = ox + (cc + 0.5) * cell, oz + (rr + 0.5) * cell
        a = ((z1 - z2) * (px - x2) + (x2 - x1) * (pz - z2)) / det
        b = ((z2 - z0) * (px - x2) + (x0 - x2) * (pz - z2)) / det
        c = 1.0 - a - b
        inside = (a >= -1e-9) & (b >= -1e-9) & (c >= -1e-9)
        if not inside.any():
            continue
        h = a * tri[0, 1] + b * tri[1, 1] + c * tri[2, 1]
        rows_out.append(rr[inside])
        cols_out.append(cc[inside])
        heights.append(h[inside])
        upward.append(np.full(int(inside.sum()), float(scene.normals[k, 1])))
    if not rows_out:
        return (np.zeros(0, int),) * 2 + (np.zeros(0),) * 2
    return (np.concatenate(rows_out), np.concatenate(cols_out), np.concatenate(heights), np.concatenate(upward))


def walkable_floors(scene: MeshScene, cell: float = 0.05, agent_radius: float = 0.18, agent_height: float = 1.5,
                    max_climb: float = 0.2, max_slope_deg: float = 45.0,
                    max_solid_height: float = 2.5) -> list[NavGrid]:
    """One `NavGrid` per floor, lowest first (module doc)."""
    lo, hi = scene.bounds
    origin = (float(lo[0]) - cell, float(lo[2]) - cell)
    shape = (int(math.ceil((hi[2] - lo[2]) / cell)) + 2, int(math.ceil((hi[0] - lo[0]) / cell)) + 2)
    if shape[0] * shape[1] > 50_000_000:
        raise NavmemError(f"scene {scene.scene_id}: {shape} cells at {cell} m is too fine a grid")
    rows, cols, heights, upward = surface_heights(scene, cell, origin, shape)
    flat = upward >= math.cos(math.radians(max_slope_deg))
    key = rows * shape[1] + cols
    stand = _has_headroom(key, heights, max_climb, agent_height) & flat
    stand &= ~_inside_solid(key, heights, upward, max_climb, max_solid_height)
    labels, levels = _floor_levels(heights, stand, max_climb, agent_height)
    if not levels:
        return []
    grids = []
    for k, level in enumerate(levels):
        pick = labels == k
        r, c, h = rows[pick], cols[pick], heights[pick]
        height = np.full(shape, -np.inf)
        np.maximum.at(height, (r, c), h)  # the highest standable surface per cell (a rug, not the floor under it)
        standable = np.isfinite(height)
        padded = np.pad(height, 1, constant_values=-np.inf)
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            neighbour = padded[1 + dr:1 + dr + shape[0], 1 + dc:1 + dc + shape[1]]
            with np.errstate(invalid="ignore"):  # -inf - -inf where neither cell has a surface
                standable &= ~(np.isfinite(neighbour) & (np.abs(neighbour - height) > max_climb))  # a ledge
        clearance = ndimage.distance_transform_edt(np.pad(standable, 1))[1:-1, 1:-1] * cell
        navigable = standable & (clearance > agent_radius)
        grids.append(NavGrid(navigable, origin, cell, agent_radius, occupied=~standable, floor_y=float(level)))
    return grids


def _has_headroom(key: np.ndarray, heights: np.ndarray, max_climb: float, agent_height: float) -> np.ndarray:
    """Per surface: no other surface of its cell lies between `max_climb` and `agent_height` above it."""
    base = heights.min() - 1.0
    span = heights.max() - base + agent_height + 1.0
    composite = key.astype(np.float64) * span + (heights - base)  # sorts by cell, then height
    order = np.sort(composite)
    lo = np.searchsorted(order, composite + max_climb, side="right")
    hi = np.searchsorted(order, composite + agent_height, side="left")
    return hi <= lo


def _inside_solid(key: np.ndarray, heights: np.ndarray, upward: np.ndarray, max_climb: float,
                  max_height: float) -> np.ndarray:
    """Per surface: the next surface of its cell above `max_climb` faces up and lies within `max_height`.

    Why: under a closed solid taller than the agent (a wardrobe, a fridge) the headroom test sees only
    the solid's bottom, at floor level, and its top, out of reach; from inside a closed mesh the first
    surface above is its top, seen from below with its outward normal up. A ceiling faces down, and a
    storey above stands higher than `max_height`, so neither counts."""
    base = heights.min() - 1.0
    span = heights.max() - base + max_climb + max_height + 1.0
    composite = key.astype(np.float64) * span + (heights - base)
    order = np.argsort(composite, kind="stable")
    sorted_composite = composite[order]
    nxt = np.searchsorted(sorted_composite, composite + max_climb, side="right")
    found = nxt < len(order)
    above = order[np.minimum(nxt, len(order) - 1)]
    return found & (key[above] == key) & (heights[above] - heights <= max_height) & (upward[above] > 0)


def _floor_levels(heights: np.ndarray, stand: np.ndarray, max_climb: float, agent_height: float,
                  min_count: int = 100) -> tuple[np.ndarray, list[float]]:
    """Which floor each surface belongs to (-1: none) and the floors' heights, lowest first.

    Standable heights are grouped where consecutive ones lie within `max_climb` (a floor, or sloped
    ground, is one dense run of heights). A group is a floor unless a larger group lies less than
    `agent_height` below it (a table top over the room's floor), or it has fewer than `min_count` cells.
    """
    labels = np.full(len(heights), -1)
    idx = np.flatnonzero(stand)
    if idx.size == 0:
        return labels, []
    order = idx[np.argsort(heights[idx], kind="stable")]
    breaks = np.flatnonzero(np.diff(heights[order]) > max_climb) + 1
    groups = np.split(order, breaks)
    medians = [float(np.median(heights[g])) for g in groups]
    levels: list[float] = []
    for g, m in zip(groups, medians):
        below = [len(o) for o, mo in zip(groups, medians) if m - agent_height < mo < m and len(o) > len(g)]
        if len(g) >= min_count and not below:
            labels[g] = len(levels)
            levels.append(m)
    return labels, levels
