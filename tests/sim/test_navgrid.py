"""NavGrid: occupancy, inflation, snapping, islands, and geodesic distance against Dijkstra."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from navmem.errors import NavmemError
from navmem.sim.grid_builders import grid_from_house
from navmem.sim.navgrid import NavGrid

TABLE = ((2.5, 2.0), (0.5, 0.3))  # centre (x, z), half extents (x, z): axis-aligned
SOFA = ((5.0, 6.0), (0.8, 0.2), 0.6)  # centre, half extents, yaw


def _centres(grid: NavGrid) -> tuple[np.ndarray, np.ndarray]:
    xs = grid.origin[0] + (np.arange(grid.shape[1]) + 0.5) * grid.cell
    zs = grid.origin[1] + (np.arange(grid.shape[0]) + 0.5) * grid.cell
    return np.meshgrid(xs, zs)


def test_cell_round_trip(grid: NavGrid) -> None:
    row, col = grid.world_to_cell((3.21, 0.0, 1.07))
    x, y, z = grid.cell_to_world(row, col)
    assert abs(x - 3.21) <= grid.cell / 2 and abs(z - 1.07) <= grid.cell / 2 and y == 0.0
    assert grid.world_to_cell((x, 0.0, z)) == (row, col)


def test_axis_aligned_box_footprint_and_inflation(grid: NavGrid) -> None:
    (cx, cz), (hx, hz) = TABLE
    gx, gz = _centres(grid)
    inside = (np.abs(gx - cx) <= hx) & (np.abs(gz - cz) <= hz)
    assert grid.occupied[inside].all()
    # Distance from each cell centre to the table's rectangle, computed directly.
    dx = np.maximum(np.abs(gx - cx) - hx, 0.0)
    dz = np.maximum(np.abs(gz - cz) - hz, 0.0)
    dist = np.hypot(dx, dz)
    near = (dist > 0) & (dist < grid.agent_radius - grid.cell)
    assert near.sum() > 100 and not grid.navigable[near].any()
    # A ring just beyond the radius but well inside room 0 (x 0.3-4.7, z 0.3-3.7) is navigable.
    ring = (dist > grid.agent_radius + grid.cell) & (dist < 0.6)
    assert ring.sum() > 100 and grid.navigable[ring].all()


def test_rotated_box_footprint(grid: NavGrid) -> None:
    (cx, cz), (hx, hz), yaw = SOFA
    rng = np.random.default_rng(0)
    # Points of the box in its own frame, placed in the world by the +y rotation of house.py:
    # local x -> (cos, -sin), local z -> (sin, cos) in (x, z).
    m = grid.cell * 0.75  # a cell is occupied when its centre is inside: keep off the very edge
    lx = rng.uniform(-hx + m, hx - m, 300)
    lz = rng.uniform(-hz + m, hz - m, 300)
    wx = cx + lx * math.cos(yaw) + lz * math.sin(yaw)
    wz = cz - lx * math.sin(yaw) + lz * math.cos(yaw)
    for x, z in zip(wx, wz):
        assert grid.occupied[grid.world_to_cell((x, 0.0, z))]
    # Points of the *mirrored* rotation lie outside the real sofa near its ends: free space there.
    far_x = cx + hx * math.cos(-yaw)
    far_z = cz - hx * math.sin(-yaw)
    assert not grid.occupied[grid.world_to_cell((far_x, 0.0, far_z))]


def test_low_and_high_objects_are_not_obstacles(grid: NavGrid) -> None:
    assert grid.is_navigable((2.0, 0.0, 6.5))  # on the rug
    assert grid.is_navigable((7.5, 0.0, 1.0))  # under the hanging lamp
    assert not grid.is_navigable((5.0, 0.0, 1.0))  # inside the wall between rooms 0 and 1
    assert not grid.is_navigable((-3.0, 0.0, 1.0))  # off the grid
    assert not grid.is_navigable((11.0, 0.0, 5.0))  # inside the bounds but outside every room


def test_snap_matches_brute_force(grid: NavGrid) -> None:
    gx, gz = _centres(grid)
    nx, nz = gx[grid.navigable], gz[grid.navigable]
    rng = np.random.default_rng(1)
    for x, z in zip(rng.uniform(0, 12, 40), rng.uniform(0, 8, 40)):
        snapped = grid.snap((x, 0.0, z), max_distance=10.0)
        assert snapped is not None and grid.is_navigable(snapped)
        brute = float(np.min(np.hypot(nx - x, nz - z)))
        got = math.hypot(snapped[0] - x, snapped[2] - z)
        # The snapped point is the nearest cell's closest point: no farther than its centre.
        assert got <= brute + 1e-6 and got >= brute - grid.cell * 0.75
    table_centre = (2.5, 0.0, 2.0)
    snapped = grid.snap(table_centre)
    assert snapped is not None and abs(snapped[2] - 2.0) > 0.3 + grid.agent_radius - grid.cell
    assert grid.snap(table_centre, max_distance=0.2) is None
    assert grid.snap((1.0, 0.0, 1.0)) == (1.0, 0.0, 1.0)


def test_islands(grid: NavGrid) -> None:
    main = grid.island_of((1.0, 0.0, 1.0))
    closet = grid.island_of((11.0, 0.0, 1.0))
    assert grid.num_islands == 2 and main == grid.largest_island and closet not in (None, main)
    assert grid.island_of((7.0, 0.0, 6.0)) == main and grid.island_of((5.0, 0.0, 1.0)) is None
    assert math.isinf(grid.geodesic_distance((1.0, 0.0, 1.0), (11.0, 0.0, 1.0)))
    assert math.isinf(grid.geodesic_distance((1.0, 0.0, 1.0), (40.0, 0.0, 1.0)))
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    pts = [grid.sample_navigable(rng_a, island=closet) for _ in range(20)]
    assert pts == [grid.sample_navigable(rng_b, island=closet) for _ in range(20)]
    assert all(grid.island_of(p) == closet for p in pts)
    assert grid.island_area(closet) == pytest.approx((2 - 0.1 - 2 * 0.18) ** 2, rel=0.15)


def test_straight_line_distances_are_exact_to_a_centimetre(grid: NavGrid) -> None:
    assert grid.geodesic_distance((1.0, 0.0, 0.6), (1.0, 0.0, 3.4)) == pytest.approx(2.8, abs=0.01)
    assert grid.geodesic_distance((6.0, 0.0, 5.0), (9.3, 0.0, 7.1)) == pytest.approx(math.hypot(3.3, 2.1), abs=0.01)
    assert grid.geodesic_distance((6.02, 0.0, 5.01), (6.02, 0.0, 5.01)) == pytest.approx(0.0, abs=0.005)
    # The nearest of several goals.
    d = grid.geodesic_distance((6.0, 0.0, 5.0), [(9.0, 0.0, 5.0), (6.0, 0.0, 7.0)])
    assert d == pytest.approx(2.0, abs=0.01)


def _dijkstra_graph(nav: np.ndarray, cell: float, knight: bool) -> coo_matrix:
    """Undirected grid graph over navigable cells; a move is allowed if every cell it crosses is navigable."""
    rows, cols = nav.shape
    moves = [((0, 1), []), ((1, 0), []), ((1, 1), [(0, 1), (1, 0)]), ((1, -1), [(0, -1), (1, 0)])]
    if knight:
        moves += [((1, 2), [(0, 1), (1, 1)]), ((2, 1), [(1, 0), (1, 1)]),
                  ((1, -2), [(0, -1), (1, -1)]), ((2, -1), [(1, 0), (1, -1)])]
    index = -np.ones(nav.shape, dtype=np.int64)
    index[nav] = np.arange(nav.sum())
    src, dst, w = [], [], []
    for (dr, dc), via in moves:
        ok = nav.copy()
        r0, r1 = 0, rows - dr
        c0, c1 = max(0, -dc), cols - max(0, dc)
        ok_sub = nav[r0:r1, c0:c1] & nav[r0 + dr:r1 + dr, c0 + dc:c1 + dc]
        for vr, vc in via:
            ok_sub &= nav[r0 + vr:r1 + vr, c0 + vc:c1 + vc]
        ok[:] = False
        ok[r0:r1, c0:c1] = ok_sub
        rr, cc = np.nonzero(ok)
        src.append(index[rr, cc])
        dst.append(index[rr + dr, cc + dc])
        w.append(np.full(rr.size, math.hypot(dr, dc) * cell))
    s, d, ww = np.concatenate(src), np.concatenate(dst), np.concatenate(w)
    n = int(nav.sum())
    both = (np.concatenate([s, d]), np.concatenate([d, s]))
    return coo_matrix((np.concatenate([ww, ww]), both), shape=(n, n)).tocsr()


def test_geodesic_agrees_with_independent_dijkstra(grid: NavGrid) -> None:
    _check_against_dijkstra(grid)


def test_geodesic_agrees_with_independent_dijkstra_in_a_generated_house() -> None:
    from navmem.scene.generate import generate_house

    _check_against_dijkstra(grid_from_house(generate_house(4)))


def _check_against_dijkstra(grid: NavGrid) -> None:
    """100 random reachable pairs: within 4% of a 16-neighbour Dijkstra, inside the 8-neighbour bias band."""
    nav = grid.navigable & (grid.islands == grid.largest_island)
    cells = np.argwhere(nav)
    index = -np.ones(nav.shape, dtype=np.int64)
    index[nav] = np.arange(len(cells))
    rng = np.random.default_rng(2)
    starts = cells[rng.choice(len(cells), 25, replace=False)]
    targets = cells[rng.choice(len(cells), (25, 4))]
    d16 = dijkstra(_dijkstra_graph(nav, grid.cell, knight=True), indices=index[starts[:, 0], starts[:, 1]])
    d8 = dijkstra(_dijkstra_graph(nav, grid.cell, knight=False), indices=index[starts[:, 0], starts[:, 1]])
    rel16, rel8 = [], []
    for k, (r, c) in enumerate(starts):
        a = grid.cell_to_world(int(r), int(c))
        for tr, tc in targets[k]:
            b = grid.cell_to_world(int(tr), int(tc))
            ours = grid.geodesic_distance(b, a)  # the field from a, read at b
            ref16, ref8 = d16[k, index[tr, tc]], d8[k, index[tr, tc]]
            if ref16 < 0.5:
                continue
            rel16.append(abs(ours - ref16) / ref16)
            # 8-neighbour paths overestimate the Euclidean length by up to 8.2% (22.5 degree lines).
            rel8.append(ours / ref8)
    assert len(rel16) >= 95
    assert max(rel16) < 0.04, f"16-neighbour Dijkstra disagrees by {max(rel16):.3f}"
    assert min(rel8) > 1 / 1.0824 - 0.01 and max(rel8) < 1.01


def test_distance_field_and_shortest_path(grid: NavGrid) -> None:
    a, b = (1.0, 0.0, 1.0), (7.0, 0.0, 6.0)
    field = grid.distance_field(b)
    assert not field.flags.writeable and np.isinf(field[~grid.navigable]).all()
    assert grid.distance_field([b]) is field  # cached by the goal
    path = grid.shortest_path(a, b)
    assert path[0] == a and path[-1] == b and len(path) >= 3  # it must bend through a doorway
    assert all(grid.segment_clear(p, q) for p, q in zip(path, path[1:]))
    length = sum(math.dist(p, q) for p, q in zip(path, path[1:]))
    assert length == pytest.approx(grid.geodesic_distance(a, b), rel=0.03)
    assert grid.shortest_path(a, (11.0, 0.0, 1.0)) == []


def test_bad_grids_raise() -> None:
    with pytest.raises(NavmemError, match="2-D bool"):
        NavGrid(np.zeros((3, 3)), (0.0, 0.0), 0.05, 0.18)
    empty = NavGrid(np.zeros((4, 4), dtype=bool), (0.0, 0.0), 0.05, 0.18)
    assert empty.snap((0.1, 0.0, 0.1)) is None and empty.largest_island is None
    with pytest.raises(NavmemError, match="no navigable cell"):
        empty.sample_navigable(np.random.default_rng(0))
