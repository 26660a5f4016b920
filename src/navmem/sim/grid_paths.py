"""Shortest paths on a grid (a `NavGrid`): descend a distance field cell by cell, then pull the chain taut.

`NavGrid.shortest_path` marches a field from the goal; `descend` follows its steepest slope from the
start (8 neighbours, no corner cutting), and `pull_string` keeps only the corners that line of sight
needs, so a path is a few waypoints rather than hundreds of cell centres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

Vec3 = tuple[float, float, float]


class Grid(Protocol):
    """What a path needs of a grid (`NavGrid` is one); a protocol, so the grid's module may import this one."""

    navigable: np.ndarray
    shape: tuple[int, ...]
    cell: float
    floor_y: float

    def world_to_cell(self, p: Sequence[float]) -> tuple[int, int]: ...

    def cell_to_world(self, row: int, col: int) -> Vec3: ...

    def segment_clear(self, a: Sequence[float], b: Sequence[float]) -> bool: ...


_DIAGONAL = math.sqrt(2.0)
_NEIGHBOURS = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))


def descend(grid: Grid, field: np.ndarray, start: Vec3, goal: Vec3) -> list[tuple[float, float]]:
    """Cell-centre chain from start down the field to goal (8 neighbours, no corner cutting)."""
    points = [(start[0], start[2])]
    row, col = grid.world_to_cell(start)
    rows, cols = grid.shape
    for _ in range(rows * cols):
        here = field[row, col]
        if here <= 1.5 * grid.cell:  # inside the source circle: the goal is in straight view
            break
        # Steepest slope, not lowest value: the lowest neighbour is biased to diagonals (longer
        # steps) and would drift off the geodesic; the slope follows the gradient within 22.5 degrees.
        best, best_rc = 0.0, None
        for dr, dc in _NEIGHBOURS:
            r, c = row + dr, col + dc
            if not (0 <= r < rows and 0 <= c < cols) or not grid.navigable[r, c]:
                continue
            if dr and dc and not (grid.navigable[row + dr, col] and grid.navigable[row, col + dc]):
                continue
            slope = (here - field[r, c]) / (_DIAGONAL if dr and dc else 1.0)
            if slope > best:
                best, best_rc = slope, (r, c)
        if best_rc is None:  # a flat spot of the discrete field; the string pull below bridges it
            break
        row, col = best_rc
        centre = grid.cell_to_world(row, col)
        points.append((centre[0], centre[2]))
    points.append((goal[0], goal[2]))
    return points


def pull_string(grid: Grid, points: list[tuple[float, float]], lookahead: int = 24) -> list[Vec3]:
    """Line-of-sight shortcutting of a point chain: keep only the corners.

    From each kept point, jump to the farthest point in view, looking past a blocked one for up to
    `lookahead` more (a staircase chain can hide a point that is in view behind it). A second pass
    over the few corners left removes any that an exhaustive check finds redundant.
    """
    y = grid.floor_y

    def clear(p: tuple[float, float], q: tuple[float, float]) -> bool:
        return grid.segment_clear((p[0], y, p[1]), (q[0], y, q[1]))

    corners = [points[0]]
    i = 0
    while i < len(points) - 1:
        best, j, misses = i + 1, i + 1, 0
        while j + 1 < len(points) and misses <= lookahead:
            j += 1
            if clear(points[i], points[j]):
                best, misses = j, 0
            else:
                misses += 1
        corners.append(points[best])
        i = best
    out = [corners[0]]
    i = 0
    while i < len(corners) - 1:
        j = next(k for k in range(len(corners) - 1, i, -1) if k == i + 1 or clear(corners[i], corners[k]))
        out.append(corners[j])
        i = j
    return [(x, y, z) for x, z in out]
