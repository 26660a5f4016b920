"""The agent-side occupancy map: back-projection, free/occupied marking, frontiers and planning."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest

from navmem.sim.base import AgentState, SimConfig
from navmem.sim.camera import backproject
from navmem.sim.map_planning import cost_to_targets
from navmem.sim.occupancy import FREE, OCCUPIED, UNKNOWN, MapConfig, OccupancyMap, frontier_mask

WALL_Z = -2.05  # a wall plane in front of the agent, at a cell centre so rounding cannot flip a cell


def _wall_depth(cfg: SimConfig) -> np.ndarray:
    """Depth image of a floor and a fronto-parallel wall WALL_Z ahead, built by hand from the pinhole model."""
    f = (cfg.width / 2) / math.tan(math.radians(cfg.hfov_deg) / 2)
    depth = np.full((cfg.height, cfg.width), abs(WALL_Z), dtype=np.float32)
    for v in range(cfg.height):
        yn = -(v + 0.5 - cfg.height / 2) / f
        if yn < 0:
            d_floor = cfg.camera_height / -yn  # z-depth where this row's rays meet the floor
            if d_floor < abs(WALL_Z):
                depth[v, :] = d_floor
    return depth


@pytest.fixture()
def wall_map() -> OccupancyMap:
    cfg = SimConfig(width=64, height=64)
    omap = OccupancyMap((0.0, 0.0, 0.0), cfg, MapConfig(cell=0.1, extent=12.0, stride=1))
    omap.integrate(_wall_depth(cfg), AgentState((0.0, 0.0, 0.0), 0.0))
    return omap


def _cell(omap: OccupancyMap, x: float, z: float) -> int:
    r, c = omap.world_to_cell(x, z)
    return int(omap.grid[int(r), int(c)])


def test_backproject_recovers_wall_plane() -> None:
    cfg = SimConfig(width=64, height=64)
    pts = backproject(_wall_depth(cfg), AgentState((0.0, 0.0, 0.0), 0.0), cfg)
    wall = pts[np.abs(pts[:, 2] - WALL_Z) < 1e-6]
    assert len(wall) > 0 and np.all(wall[:, 1] > 0)
    floor = pts[np.abs(pts[:, 1]) < 1e-6]
    assert len(floor) > 0 and np.all(floor[:, 2] > WALL_Z)


def test_backproject_rotated_heading() -> None:
    """At heading +90 deg the agent faces -x: the image centre lands on -x."""
    cfg = SimConfig(width=8, height=8)
    depth = np.full((8, 8), 3.0, dtype=np.float32)
    pts = backproject(depth, AgentState((1.0, 0.0, 2.0), math.pi / 2), cfg).reshape(8, 8, 3)
    centre = pts[3:5, 3:5].reshape(-1, 3).mean(axis=0)
    assert centre[0] == pytest.approx(1.0 - 3.0, abs=1e-9)
    assert centre[2] == pytest.approx(2.0, abs=1e-9)


def test_wall_in_front_is_occupied(wall_map: OccupancyMap) -> None:
    # Every cell of the wall inside the field of view (|x| < |z| tan 45 deg) is an obstacle.
    for x in np.arange(-1.85, 1.9, 0.1):
        assert _cell(wall_map, x, WALL_Z) == OCCUPIED, x


def test_floor_between_is_free_and_rest_unknown(wall_map: OccupancyMap) -> None:
    for z in np.arange(-1.75, -0.3, 0.1):
        for x in np.arange(-0.6 * abs(z), 0.6 * abs(z), 0.1):
            assert _cell(wall_map, x, z) == FREE, (x, z)
    assert _cell(wall_map, 0.05, WALL_Z - 0.5) == UNKNOWN  # behind the wall
    assert _cell(wall_map, 0.05, 1.55) == UNKNOWN  # behind the agent
    assert _cell(wall_map, 3.05, -1.05) == UNKNOWN  # outside the field of view
    assert _cell(wall_map, 0.05, 0.05) == FREE  # the agent's own footprint


def test_occupied_is_sticky(wall_map: OccupancyMap) -> None:
    """A later view that sees floor through the same cells never clears an obstacle."""
    before = wall_map.grid == OCCUPIED
    cfg = wall_map.sim_config
    wall_map.integrate(np.full((cfg.height, cfg.width), cfg.max_depth, np.float32), AgentState((0.0, 0.0, 0.0), 0.0))
    assert np.all(wall_map.grid[before] == OCCUPIED)


def test_frontier_on_hand_built_map() -> None:
    grid = np.zeros((20, 20), dtype=np.int8)
    grid[5:15, 5:15] = FREE
    grid[15, 4:16] = OCCUPIED
    grid[4:16, 4] = OCCUPIED
    grid[4:16, 15] = OCCUPIED  # row 4 between cols 5..14 stays unknown: the open side
    grid[4, 4] = grid[4, 15] = OCCUPIED
    grid[18, 18] = FREE  # an isolated one-cell patch next to unknown: noise
    trav = grid == FREE
    front = frontier_mask(grid, trav, min_cells=3)
    expected = np.zeros_like(front)
    expected[5, 5:15] = True
    assert np.array_equal(front, expected)
    assert frontier_mask(grid, trav, min_cells=1)[18, 18]


def _dijkstra(passable: np.ndarray, targets: np.ndarray, cell: float) -> np.ndarray:
    """Independent 8-neighbour Dijkstra from the targets (reference for the fast-marching cost)."""
    dist = np.full(passable.shape, np.inf)
    heap = [(0.0, r, c) for r, c in zip(*np.nonzero(targets & passable))]
    for _, r, c in heap:
        dist[r, c] = 0.0
    heapq.heapify(heap)
    while heap:
        d, r, c = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr, cc = r + dr, c + dc
                if (dr or dc) and 0 <= rr < passable.shape[0] and 0 <= cc < passable.shape[1] and passable[rr, cc]:
                    nd = d + cell * math.hypot(dr, dc)
                    if nd < dist[rr, cc]:
                        dist[rr, cc] = nd
                        heapq.heappush(heap, (nd, rr, cc))
    return dist


def test_cost_to_targets_matches_dijkstra_around_a_wall() -> None:
    passable = np.ones((40, 40), dtype=bool)
    passable[5:35, 20] = False  # a wall with gaps at both ends
    passable[:, 0] = False
    targets = np.zeros_like(passable)
    targets[20, 30] = True
    cost = cost_to_targets(passable, targets, 0.1)
    ref = _dijkstra(passable, targets, 0.1)
    assert np.array_equal(np.isfinite(cost), np.isfinite(ref))
    far = np.isfinite(ref) & (ref > 1.0)
    rel = np.abs(cost[far] - ref[far]) / ref[far]
    assert np.median(rel) < 0.06 and rel.max() < 0.12


def _room_with_wall(cell: float) -> tuple[OccupancyMap, int, int, int]:
    """A free 4 m square with a wall along x = 0 from z = -2 to z = 1.2 (the way round is at
    positive z); the map and the wall's first row, last row (exclusive) and column."""
    omap = OccupancyMap((0.0, 0.0, 0.0), SimConfig(), MapConfig(cell=cell, extent=10.0))
    r0, c0 = omap.world_to_cell(-2.0, -2.0)
    r1, c1 = omap.world_to_cell(2.0, 2.0)
    omap.grid[int(r0): int(r1), int(c0): int(c1)] = FREE
    wr0, wc = omap.world_to_cell(0.0, -2.0)
    wr1, _ = omap.world_to_cell(0.0, 1.2)
    omap.grid[int(wr0): int(wr1), int(wc)] = OCCUPIED
    return omap, int(wr0), int(wr1), int(wc)


def test_waypoint_goes_around_obstacle() -> None:
    omap, wr0, wr1, wc = _room_with_wall(0.1)
    omap.invalidate()
    targets = omap.disc_targets(np.array([[1.5, -1.0]]), 0.3)
    plan = omap.plan((-1.5, 0.0, -1.0), targets, lookahead=3.0)
    assert plan is not None and plan.waypoint[1] > -0.9  # heads towards the gap, not straight through the wall
    # The detour (round the wall end at z = 1.2 plus inflation) is much longer than the straight 3 m.
    assert 5.0 < plan.cost < 7.5
    wall_blocked = omap.blocked()
    assert wall_blocked[int(wr0) + 5, int(wc) + 2]  # inflation covers 0.2 m beside the wall


def test_standing_cell_is_on_the_objects_side_of_a_wall() -> None:
    """A free cell right behind a wall is nearer to the object, but only one in sight of it counts."""
    # A tall wall along x = 0 with a doorway at z in [1.2, 2.0); the object sits against it at x = 0.3.
    omap, wr0, wr1, wc = _room_with_wall(0.05)
    omap.tall[wr0:wr1, wc] = True
    obj = np.array([[0.15, -1.0], [0.15, -0.95], [0.15, -0.9]])
    orow, ocol = omap.world_to_cell(obj[:, 0], obj[:, 1])
    omap.grid[orow, ocol] = OCCUPIED
    # A low sofa in front of the object on its side: sight passes over it, standing does not.
    sr0, sc0 = omap.world_to_cell(0.35, -1.6)
    sr1, sc1 = omap.world_to_cell(1.0, -0.4)
    omap.grid[int(sr0): int(sr1), int(sc0): int(sc1)] = OCCUPIED
    omap.invalidate()
    field = omap.cost_field((-1.5, 0.0, -1.0), allow_unknown=False)
    own = omap.disc_targets(obj, 0.05)
    cell = omap.standing_cell(field, 0.15, -0.95, 2.0, own, obj)
    assert cell is not None
    x, z = omap.cell_to_world(*cell)
    assert x > 0.05  # beyond the wall, on the object's side (past the sofa's end)
    assert math.hypot(x - 0.15, z + 0.95) < 1.3
    # Without the wall's height information the nearer cell behind the wall would win.
    omap.tall[:] = False
    x2, _ = omap.cell_to_world(*omap.standing_cell(field, 0.15, -0.95, 2.0, own, obj))
    assert x2 < 0.0
