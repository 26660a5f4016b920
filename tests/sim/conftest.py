"""Fixtures for the simulator tests: a hand-built house and a renderer test double.

The hand-built house (12 m x 8 m footprint, walls 0.1 m thick, 1 m doorways):

    z=8 +-------------------------+
        |        room 2           |      a yawed box at (5, 6); a rug and a hanging lamp
    z=4 +--door--+------------door+----+
        | room 0 door   room 1    |room|  room 3 (x 10-12, z 0-2) is sealed: its own island
        | table  |                | 3  |
    z=0 +--------+----------------+----+
       x=0      x=5             x=10  x=12
"""

from __future__ import annotations

import numpy as np
import pytest

from navmem.scene.house import Box, Door, House, Room, SceneObject
from navmem.sim.base import AgentState, SimConfig

WALL_T = 0.1
WALL_H = 2.5
GREY = (0.5, 0.5, 0.5)


class _Ids:
    def __init__(self) -> None:
        self.next = 1

    def __call__(self) -> int:
        self.next += 1
        return self.next - 1


def _obj(ids: _Ids, category: str, room: int, boxes: list[Box], yaw: float = 0.0) -> SceneObject:
    c = boxes[0].center
    size = tuple(2 * h for h in boxes[0].half_extents)
    return SceneObject(ids(), category, "grey", "plaster", room, (c[0], 0.0, c[2]), yaw, size, tuple(boxes))


def _wall_x(z: float, xa: float, xb: float, gaps: list[tuple[float, float]]) -> list[Box]:
    """Wall boxes along x at depth z from xa to xb, leaving the gap intervals open."""
    boxes, cur = [], xa
    for g0, g1 in sorted(gaps) + [(xb, xb)]:
        if g0 > cur:
            half = ((g0 - cur) / 2 + WALL_T / 2, WALL_H / 2, WALL_T / 2)
            boxes.append(Box(((cur + g0) / 2, WALL_H / 2, z), half, 0.0, GREY))
        cur = g1
    return boxes


def _wall_z(x: float, za: float, zb: float, gaps: list[tuple[float, float]]) -> list[Box]:
    """Wall boxes along z at x from za to zb, leaving the gap intervals open."""
    return [Box(b.center[::-1], b.half_extents[::-1], 0.0, GREY) for b in _wall_x(x, za, zb, gaps)]


def build_house() -> House:
    """The house drawn in the module docstring."""
    ids = _Ids()
    rooms = (
        Room(0, "bedroom", (0.0, 0.0, 5.0, 4.0)),
        Room(1, "kitchen", (5.0, 0.0, 10.0, 4.0)),
        Room(2, "living_room", (0.0, 4.0, 10.0, 8.0)),
        Room(3, "closet", (10.0, 0.0, 12.0, 2.0)),
    )
    doors = (
        Door(0, 1, (5.0, 0.0, 2.0), 1.0, "z"),
        Door(0, 2, (2.5, 0.0, 4.0), 1.0, "x"),
        Door(1, 2, (8.0, 0.0, 4.0), 1.0, "x"),
    )
    objects = [
        _obj(ids, "floor", -1, [Box(((r.bounds[0] + r.bounds[2]) / 2, -0.05, (r.bounds[1] + r.bounds[3]) / 2),
                                    ((r.bounds[2] - r.bounds[0]) / 2, 0.05, (r.bounds[3] - r.bounds[1]) / 2), 0.0, GREY)
                                for r in rooms]),
        _obj(ids, "ceiling", -1, [Box((6.0, WALL_H + 0.05, 4.0), (6.0, 0.05, 4.0), 0.0, GREY)]),
        _obj(ids, "wall", -1, _wall_x(0.0, 0.0, 12.0, []) + _wall_x(8.0, 0.0, 10.0, [])
             + _wall_z(0.0, 0.0, 8.0, []) + _wall_z(10.0, 0.0, 8.0, [])),
        _obj(ids, "wall", -1, _wall_x(4.0, 0.0, 10.0, [(2.0, 3.0), (7.5, 8.5)]) + _wall_z(5.0, 0.0, 4.0, [(1.5, 2.5)])),
        _obj(ids, "wall", 3, _wall_x(2.0, 10.0, 12.0, []) + _wall_z(12.0, 0.0, 2.0, [])),
        _obj(ids, "table", 0, [Box((2.5, 0.4, 2.0), (0.5, 0.4, 0.3), 0.0, (0.6, 0.4, 0.2))]),
        _obj(ids, "sofa", 2, [Box((5.0, 0.5, 6.0), (0.8, 0.5, 0.2), 0.6, (0.2, 0.3, 0.6))], yaw=0.6),
        _obj(ids, "rug", 2, [Box((2.0, 0.005, 6.5), (1.0, 0.005, 0.7), 0.0, (0.8, 0.1, 0.1))]),
        _obj(ids, "lamp", 1, [Box((7.5, 1.9, 1.0), (0.3, 0.1, 0.3), 0.0, (1.0, 1.0, 0.8))]),
    ]
    return House(seed=7, rooms=rooms, doors=doors, objects=tuple(objects), wall_height=WALL_H,
                 bounds=(0.0, 0.0, 12.0, 8.0), generator={"kind": "hand-built test house"})


class FakeRenderer:
    """A renderer test double: uniform images of the configured size, recording its calls."""

    def __init__(self, house: House, config: SimConfig) -> None:
        self.house = house
        self.config = config
        self.calls: list[AgentState] = []
        self.closed = False

    def render(self, state: AgentState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Images that encode the state (a pure function of it), so tests can tell observations apart."""
        self.calls.append(state)
        h, w = self.config.height, self.config.width
        x, _, z = state.position
        rgb = np.full((h, w, 3), int(round(x * 40 + z * 400 + state.heading * 10)) % 256, dtype=np.uint8)
        depth = np.full((h, w), 1.0, dtype=np.float32)
        semantic = np.full((h, w), -1, dtype=np.int32)
        return rgb, depth, semantic

    def close(self) -> None:
        """Mark closed."""
        self.closed = True


@pytest.fixture(scope="session")
def house() -> House:
    """The hand-built house."""
    return build_house()


@pytest.fixture(scope="session")
def grid(house: House):
    """Its navigation grid at the default settings."""
    from navmem.sim.grid_builders import grid_from_house

    return grid_from_house(house)


@pytest.fixture(scope="session")
def fake_renderer() -> type[FakeRenderer]:
    """The renderer test double's class, usable as a renderer factory."""
    return FakeRenderer
