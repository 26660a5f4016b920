"""Navigation grids built from a navmem house's boxes, or from a top-down occupancy map.

A house is rasterised onto a square grid in the floor plane (rows along +z, columns along +x).
A cell is *blocked* when its centre lies inside the footprint of any box that reaches into the
agent's body height, or outside the house; it is *navigable* when its centre is more than
`agent_radius` from every blocked cell's centre (Euclidean distance transform). A top-down map
(habitat's ``get_topdown_view``, a floor plan) is navigable as given. Both are padded with a
blocked border so the distance transform sees the outside as an obstacle.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from navmem.errors import NavmemError
from navmem.scene.house import House
from navmem.sim.navgrid import NavGrid

_PAD_CELLS = 3  # blocked border so the distance transform sees the outside as an obstacle


def grid_from_house(
    house: House, cell: float = 0.05, agent_radius: float = 0.18, agent_height: float = 1.5
) -> NavGrid:
    """Rasterise a house: obstacles are boxes whose vertical span overlaps (0.05, agent_height)."""
    x0, z0, x1, z1 = house.bounds
    if not (x1 > x0 and z1 > z0):
        raise NavmemError(f"house {house.scene_id}: empty bounds {house.bounds}")
    ox, oz = x0 - _PAD_CELLS * cell, z0 - _PAD_CELLS * cell
    cols = int(math.ceil((x1 - x0) / cell)) + 2 * _PAD_CELLS
    rows = int(math.ceil((z1 - z0) / cell)) + 2 * _PAD_CELLS
    occupied = np.zeros((rows, cols), dtype=bool)
    inside = np.zeros((rows, cols), dtype=bool)
    for room in house.rooms:
        rx0, rz0, rx1, rz1 = room.bounds
        _fill_box(inside, ox, oz, cell, ((rx0 + rx1) / 2, (rz0 + rz1) / 2), ((rx1 - rx0) / 2, (rz1 - rz0) / 2), 0.0)
    for door in house.doors:
        # A doorway may sit in the gap between two rooms' rectangles (the wall's thickness).
        half = (door.width / 2, 0.3) if door.axis == "x" else (0.3, door.width / 2)
        _fill_box(inside, ox, oz, cell, (door.center[0], door.center[2]), half, 0.0)
    for obj in house.objects:
        for box in obj.parts:
            cy, hy = box.center[1], box.half_extents[1]
            if obj.category == "floor" and cy + hy <= 0.05:
                _fill_box(inside, ox, oz, cell, (box.center[0], box.center[2]),
                          (box.half_extents[0], box.half_extents[2]), box.yaw)
            if cy + hy > 0.05 and cy - hy < agent_height:
                # Cell-centre test only, as the generator's reachability check (scene/walkable.py)
                # does: growing thin parts would narrow passages it has accepted as open.
                _fill_box(occupied, ox, oz, cell, (box.center[0], box.center[2]),
                          (box.half_extents[0], box.half_extents[2]), box.yaw)
    free = inside & ~occupied
    # Clearance is measured between cell centres, the same rule as the generator's reachability
    # check (scene/walkable.py), so every house it accepts is connected here too.
    clearance = ndimage.distance_transform_edt(free) * cell
    navigable = free & (clearance > agent_radius)
    return NavGrid(navigable, (ox, oz), cell, agent_radius, occupied=occupied | ~inside)

def grid_from_occupancy(
    navigable: np.ndarray, cell: float, origin: tuple[float, float] = (0.0, 0.0), agent_radius: float = 0.18,
    floor_y: float = 0.0, min_island_area: float = 0.1,
) -> NavGrid:
    """A grid from a top-down map whose True cells are already navigable (habitat's ``get_topdown_view``).

    Rows run along +z and columns along +x from `origin` (x, z), the lower corner of cell (0, 0),
    as habitat rasterises its navmesh. No inflation: the map was made for the agent's radius.
    Islands smaller than `min_island_area` m² are dropped: a cell that touches the floor only
    at a corner is a rasterisation fragment, unreachable along the grid's 4 neighbours.
    """
    mask = np.asarray(navigable)
    if mask.ndim != 2 or mask.size == 0:
        raise NavmemError(f"an occupancy map must be a non-empty 2-D array, got shape {mask.shape}")
    if mask.dtype != bool:
        if not np.issubdtype(mask.dtype, np.number) or not np.isin(mask, (0, 1)).all():
            raise NavmemError(f"an occupancy map must hold booleans or 0/1, got {mask.dtype} values")
        mask = mask.astype(bool)
    if not (math.isfinite(cell) and cell > 0):
        raise NavmemError(f"cell size must be a positive number of metres, got {cell}")
    padded = np.pad(mask, _PAD_CELLS, constant_values=False)
    labels, count = ndimage.label(padded)
    sizes = np.bincount(labels.ravel(), minlength=count + 1) * cell**2
    keep = sizes >= float(min_island_area)
    keep[0] = False
    padded = keep[labels]
    ox, oz = float(origin[0]) - _PAD_CELLS * cell, float(origin[1]) - _PAD_CELLS * cell
    return NavGrid(padded, (ox, oz), cell, agent_radius, floor_y=floor_y)


def _fill_box(
    mask: np.ndarray, ox: float, oz: float, cell: float, center: tuple[float, float],
    half: tuple[float, float], yaw: float,
) -> None:
    """Set every cell whose centre lies in the oriented rectangle (yaw about +y, see scene/house.py)."""
    c, s = math.cos(yaw), math.sin(yaw)
    # Axis-aligned extent of the rotated rectangle bounds the cells to test.
    ex = abs(half[0] * c) + abs(half[1] * s)
    ez = abs(half[0] * s) + abs(half[1] * c)
    c_lo = max(int(math.floor((center[0] - ex - ox) / cell)), 0)
    c_hi = min(int(math.ceil((center[0] + ex - ox) / cell)) + 1, mask.shape[1])
    r_lo = max(int(math.floor((center[1] - ez - oz) / cell)), 0)
    r_hi = min(int(math.ceil((center[1] + ez - oz) / cell)) + 1, mask.shape[0])
    if c_lo >= c_hi or r_lo >= r_hi:
        return
    xs = ox + (np.arange(c_lo, c_hi) + 0.5) * cell - center[0]
    zs = oz + (np.arange(r_lo, r_hi) + 0.5) * cell - center[1]
    dx, dz = np.meshgrid(xs, zs)
    # World -> box frame: the box's local x axis is (cos yaw, -sin yaw) in (x, z), its z axis (sin yaw, cos yaw).
    lx = dx * c - dz * s
    lz = dx * s + dz * c
    eps = 1e-9
    mask[r_lo:r_hi, c_lo:c_hi] |= (np.abs(lx) <= half[0] + eps) & (np.abs(lz) <= half[1] + eps)
