"""A coarse walkability check for generated houses (the generator's own, not the simulator's grid).

It mirrors the simulator's rule: the footprint of every box whose vertical span overlaps the agent's
body band (0.05 m, 1.5 m) is an obstacle, then obstacles are inflated by the agent radius. The
generator uses `RoomGrid` while furnishing a room to reject placements that wall off a doorway,
cut the room in two or leave an object out of reach; `house_reachability` checks a whole house.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from navmem.scene.house import Box, House, Room

CELL = 0.05
AGENT_RADIUS = 0.18
BAND = (0.05, 1.5)
REACH = 0.6  # an object counts as reachable if a walkable cell lies this close to its footprint
_FOUR = ndimage.generate_binary_structure(2, 1)  # 4-connectivity: stricter than the simulator's moves


def in_band(box: Box, band: tuple[float, float] = BAND) -> bool:
    """True if the box's vertical span overlaps the agent's body band."""
    return box.center[1] - box.half_extents[1] < band[1] and box.center[1] + box.half_extents[1] > band[0]


def box_mask(box: Box, xs: np.ndarray, zs: np.ndarray, grow: float = 0.0) -> np.ndarray:
    """Cells (rows = z, cols = x) whose centres fall inside the box's footprint grown by `grow`."""
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    dx = xs[None, :] - box.center[0]
    dz = zs[:, None] - box.center[2]
    lx = c * dx - s * dz  # world -> box frame: the transpose of the yaw rotation
    lz = s * dx + c * dz
    return (np.abs(lx) <= box.half_extents[0] + grow) & (np.abs(lz) <= box.half_extents[2] + grow)


def _inflate(occ: np.ndarray, cell: float, radius: float) -> np.ndarray:
    """Free cells at least radius (plus half a cell, for the grid's coarseness) from every obstacle.

    Together with footprints grown by half a cell when rasterised, this errs on the blocked side:
    a gap the grid calls passable is at least 2 * radius wide in the real geometry.
    """
    return ndimage.distance_transform_edt(~occ) * cell > radius + cell / 2


@dataclass
class RoomGrid:
    """Occupancy of one room's rectangle; walls on its border are blocked except at its doorways."""

    room: Room
    doors: list[tuple[float, float]]  # approach points 0.35 m inside the room, one per doorway
    xs: np.ndarray
    zs: np.ndarray
    base: np.ndarray  # walls only

    @staticmethod
    def build(room: Room, door_gaps: Iterable[tuple[str, float, float, float]], wall_half: float = 0.05) -> RoomGrid:
        """`door_gaps`: (axis, fixed, lo, hi) openings in this room's walls."""
        x0, z0, x1, z1 = room.bounds
        xs = np.arange(x0 + CELL / 2, x1, CELL)
        zs = np.arange(z0 + CELL / 2, z1, CELL)
        # the same rule as a rasterised wall box: blocked within half a wall plus half a cell of the line
        edge = wall_half + CELL / 2 + 1e-9
        inner_x = (xs > x0 + edge) & (xs < x1 - edge)
        inner_z = (zs > z0 + edge) & (zs < z1 - edge)
        base = ~(inner_z[:, None] & inner_x[None, :])
        doors = []
        for axis, fixed, lo, hi in door_gaps:
            if axis == "x":  # wall at z = fixed, opening along x
                base[np.ix_(np.abs(zs - fixed) <= edge + CELL, (xs > lo + CELL / 2) & (xs < hi - CELL / 2))] = False
                inward = 0.35 if abs(fixed - z0) < 1e-6 else -0.35
                doors.append(((lo + hi) / 2, fixed + inward))
            else:
                base[np.ix_((zs > lo + CELL / 2) & (zs < hi - CELL / 2), np.abs(xs - fixed) <= edge + CELL)] = False
                inward = 0.35 if abs(fixed - x0) < 1e-6 else -0.35
                doors.append((fixed + inward, (lo + hi) / 2))
        return RoomGrid(room, doors, xs, zs, base)

    def cell(self, x: float, z: float) -> tuple[int, int]:
        """Row and column of the cell containing (x, z), clipped to the grid."""
        r = int(np.clip((z - self.room.bounds[1]) // CELL, 0, len(self.zs) - 1))
        c = int(np.clip((x - self.room.bounds[0]) // CELL, 0, len(self.xs) - 1))
        return r, c

    def blocked(self, boxes: Iterable[Box]) -> np.ndarray:
        """Walls plus the footprints of the boxes that reach into the body band."""
        occ = self.base.copy()
        for b in boxes:
            if in_band(b):
                occ |= box_mask(b, self.xs, self.zs, grow=CELL / 2)
        return occ

    def check(self, objects: list[tuple[Box, ...]], targets: list[tuple[Box, ...]] | None = None,
              min_fraction: float = 0.9) -> bool:
        """Walkable enough: doorways joined, few unreachable pockets, every target within REACH of it."""
        occ = self.blocked(b for parts in objects for b in parts)
        free = _inflate(occ, CELL, AGENT_RADIUS)
        labels, _ = ndimage.label(free, structure=_FOUR)
        door_labels = {int(labels[self.cell(x, z)]) for x, z in self.doors}
        if 0 in door_labels or len(door_labels) != 1:
            return False
        main = labels == door_labels.pop()
        if main.sum() < min_fraction * free.sum():
            return False
        for parts in targets if targets is not None else objects:
            near = np.zeros_like(main)
            for b in parts:
                near |= box_mask(b, self.xs, self.zs, grow=REACH)
            if not (near & main).any():
                return False
        return True


@dataclass(frozen=True)
class Reachability:
    """Whole-house result: share of free cells in the largest component, doors reached, per-room share."""

    largest_fraction: float
    doors_reached: int
    doors_total: int
    room_fraction: dict[int, float]


def house_reachability(house: House, cell: float = CELL, radius: float = AGENT_RADIUS) -> Reachability:
    """Rasterise the whole house, inflate by the radius and flood-fill from the largest free region."""
    x0, z0, x1, z1 = house.bounds
    xs = np.arange(x0 - 0.5 + cell / 2, x1 + 0.5, cell)
    zs = np.arange(z0 - 0.5 + cell / 2, z1 + 0.5, cell)
    inside = np.zeros((len(zs), len(xs)), dtype=bool)
    for r in house.rooms:
        inside |= (zs[:, None] > r.bounds[1]) & (zs[:, None] < r.bounds[3]) & (xs[None, :] > r.bounds[0]) & (xs[None, :] < r.bounds[2])
    occ = ~inside
    for obj in house.objects:
        for b in obj.parts:
            if in_band(b):
                occ |= box_mask(b, xs, zs, grow=cell / 2)
    free = _inflate(occ, cell, radius)
    labels, n = ndimage.label(free, structure=_FOUR)
    if n == 0:
        return Reachability(0.0, 0, len(house.doors), {r.room_id: 0.0 for r in house.rooms})
    sizes = np.bincount(labels.ravel())[1:]
    main = labels == int(np.argmax(sizes)) + 1

    def at(x: float, z: float) -> bool:
        """Whether the cell holding (x, z) is in the main component."""
        return bool(main[int((z - zs[0] + cell / 2) // cell), int((x - xs[0] + cell / 2) // cell)])

    reached = sum(at(d.center[0], d.center[2]) for d in house.doors)
    room_fraction = {}
    for r in house.rooms:
        m = (zs[:, None] > r.bounds[1]) & (zs[:, None] < r.bounds[3]) & (xs[None, :] > r.bounds[0]) & (xs[None, :] < r.bounds[2])
        room_fraction[r.room_id] = float((main & m).sum() / max(1, (free & m).sum()))
    return Reachability(float(main.sum() / free.sum()), int(reached), len(house.doors), room_fraction)
