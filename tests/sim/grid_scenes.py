"""The hand-drawn scenes of the protocol-only test simulator (`grid_sim.GridSim`).

A scene is an occupancy grid at CELL metres (0 free, else the instance id of what fills the cell):
rooms, walls with doorways and a few pieces of furniture as pillars from floor to ceiling, its
floor at y = FLOOR_Y rather than 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navmem.scene.house import Box, Room, SceneObject

CELL = 0.1
FLOOR_Y = 0.4  # not 0: the seam must not assume a floor at height 0
WALL_H = 2.5
WALL_ID, FLOOR_ID, CEILING_ID = 1, 2, 3
SNAP = 1.5


@dataclass(frozen=True)
class GridScene:
    """A scene: its occupancy (blocked cells hold an instance id, 0 free), rooms and objects."""

    scene_id: str
    ids: np.ndarray  # (rows, cols) int32: 0 free, else the instance id of what fills the cell
    rooms: tuple[Room, ...]
    objects: tuple[SceneObject, ...]


def _box(ids: np.ndarray, x0: float, z0: float, x1: float, z1: float, value: int) -> None:
    ids[int(round(z0 / CELL)):int(round(z1 / CELL)), int(round(x0 / CELL)):int(round(x1 / CELL))] = value


def _object(ids: np.ndarray, iid: int, category: str, room: int, x: float, z: float, hx: float, hz: float,
            colour: str) -> SceneObject:
    _box(ids, x - hx, z - hz, x + hx, z + hz, iid)
    box = Box((x, FLOOR_Y + WALL_H / 2, z), (hx, WALL_H / 2, hz), 0.0, (0.5, 0.5, 0.5))
    return SceneObject(iid, category, colour, "wood", room, (x, FLOOR_Y, z), 0.0, (2 * hx, WALL_H, 2 * hz), (box,))


def four_rooms(scene_id: str = "grid_four_rooms") -> GridScene:
    """A 10 m x 8 m flat: four rooms around a cross of walls with doorways, eight pillars of furniture."""
    ids = np.zeros((80, 100), dtype=np.int32)
    _box(ids, 0, 0, 10, 0.2, WALL_ID), _box(ids, 0, 7.8, 10, 8, WALL_ID)
    _box(ids, 0, 0, 0.2, 8, WALL_ID), _box(ids, 9.8, 0, 10, 8, WALL_ID)
    _box(ids, 4.9, 0, 5.1, 8, WALL_ID), _box(ids, 0, 3.9, 10, 4.1, WALL_ID)
    for x0, z0, x1, z1 in ((4.9, 1.4, 5.1, 2.6), (4.9, 5.4, 5.1, 6.6), (1.9, 3.9, 3.1, 4.1), (6.9, 3.9, 8.1, 4.1)):
        _box(ids, x0, z0, x1, z1, 0)  # doorways, 1.2 m wide
    rooms = (Room(0, "bedroom", (0.2, 0.2, 4.9, 3.9)), Room(1, "kitchen", (5.1, 0.2, 9.8, 3.9)),
             Room(2, "living room", (0.2, 4.1, 4.9, 7.8)), Room(3, "office", (5.1, 4.1, 9.8, 7.8)))
    objects = (
        _object(ids, 10, "bed", 0, 1.2, 1.2, 0.6, 0.5, "blue"),
        _object(ids, 11, "lamp", 0, 4.3, 3.2, 0.2, 0.2, "white"),
        _object(ids, 12, "fridge", 1, 9.2, 0.9, 0.3, 0.3, "grey"),
        _object(ids, 13, "table", 1, 7.4, 2.6, 0.5, 0.4, "brown"),
        _object(ids, 14, "sofa", 2, 1.0, 6.8, 0.6, 0.4, "red"),
        _object(ids, 15, "plant", 2, 4.2, 5.0, 0.2, 0.2, "green"),
        _object(ids, 16, "desk", 3, 9.0, 7.0, 0.5, 0.4, "black"),
        _object(ids, 17, "bookshelf", 3, 6.0, 7.3, 0.5, 0.2, "brown"),
    )
    return GridScene(scene_id, ids, rooms, objects)
