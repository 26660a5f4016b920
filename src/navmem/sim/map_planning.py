"""Planning over an agent's map: fast marching to a set of target cells, then steepest descent.

`cost_to_targets` runs fast marching (scikit-fmm) from target cells over the passable ones, unknown
cells optionally at twice the cost; a `CostField` holds such a field from the agent's cell over the
crop of the map that is known (`OccupancyMap.cost_field` builds it) and turns it into a `Plan`: the
waypoint `lookahead` metres along the cheapest path, found by `descend`ing from the target.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import skfmm

_NEIGHBOURS_8 = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


class CellMap(Protocol):
    """What a cost field needs of its map (`OccupancyMap` is one): cell size and cell centres."""

    config: Any  # has `cell`, metres per cell

    def cell_to_world(self, row: int, col: int) -> tuple[float, float]: ...


@dataclass(frozen=True)
class Plan:
    """Where to steer next (world x, z) and the path cost (metres) from the agent to the target."""

    waypoint: tuple[float, float]
    cost: float


class CostField:
    """Path cost from the agent over a crop of the map (`OccupancyMap.cost_field`), and paths on it."""

    def __init__(self, cost: np.ndarray, rs: slice, cs: slice, agent: tuple[int, int], omap: CellMap) -> None:
        """Wrap a cost crop whose cell (0, 0) is map cell (rs.start, cs.start)."""
        self.cost, self.rs, self.cs, self.agent, self.map = cost, rs, cs, agent, omap

    def at(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Costs at map cells (inf outside the crop)."""
        r = np.asarray(rows) - self.rs.start
        c = np.asarray(cols) - self.cs.start
        ok = (r >= 0) & (r < self.cost.shape[0]) & (c >= 0) & (c < self.cost.shape[1])
        out = np.full(np.shape(r), np.inf)
        out[ok] = self.cost[r[ok], c[ok]]
        return out

    def cost_at(self, cell: tuple[int, int]) -> float:
        """Cost at one map cell (inf outside the crop)."""
        return float(self.at(np.array([cell[0]]), np.array([cell[1]]))[0])

    def nearest(self, targets: np.ndarray) -> tuple[int, int] | None:
        """The target cell (map indices, from a full-size mask) with the lowest finite cost."""
        sub = targets[self.rs, self.cs]
        if not sub.any():
            return None
        masked = np.where(sub, self.cost, np.inf)
        i = int(np.argmin(masked))
        if not np.isfinite(masked.flat[i]):
            return None
        r, c = divmod(i, self.cost.shape[1])
        return r + self.rs.start, c + self.cs.start

    def plan_to(self, target: tuple[int, int], lookahead: float) -> Plan | None:
        """Steering waypoint `lookahead` metres along the cheapest path to a map cell; None if unreachable."""
        cost = self.cost_at(target)
        if not np.isfinite(cost):
            return None
        local = (target[0] - self.rs.start, target[1] - self.cs.start)
        path = descend(self.cost, local, max_cells=self.cost.size)  # from the target down to the agent
        k = max(1, int(round(lookahead / self.map.config.cell)))
        r, c = path[max(0, len(path) - 1 - k)]
        return Plan(self.map.cell_to_world(r + self.rs.start, c + self.cs.start), cost)


def cost_to_targets(passable: np.ndarray, targets: np.ndarray, cell: float, slow: np.ndarray | None = None) -> np.ndarray:
    """Travel cost (metres at unit speed) from every cell to the nearest target cell; inf where unreachable.

    `passable` cells may be crossed, `targets` (a subset) are the sources; cells in `slow` cost twice as
    much per metre (used for optimistic planning through unknown space).
    """
    targets = targets & passable
    out = np.full(passable.shape, np.inf)
    if not targets.any():
        return out
    phi = np.where(targets, -1.0, 1.0)
    phi = np.ma.MaskedArray(phi, mask=~passable)
    try:
        if slow is None:
            field = skfmm.distance(phi, dx=cell, order=1)
        else:
            field = skfmm.travel_time(phi, np.where(slow, 0.5, 1.0), dx=cell, order=1)
    except ValueError:  # no zero contour: the targets touch no passable non-target cell
        out[targets] = 0.0
        return out
    data = np.ma.filled(field, np.inf)
    out[:] = np.where(np.isfinite(data), np.maximum(data, 0.0), np.inf)
    out[targets] = 0.0
    return out


def descend(cost: np.ndarray, start: tuple[int, int], max_cells: int) -> list[tuple[int, int]]:
    """Cells visited by steepest descent on `cost` from `start`, at most `max_cells` of them."""
    path = [start]
    r, c = start
    h, w = cost.shape
    for _ in range(max_cells):
        here = cost[r, c]
        if here <= 0.0:
            break
        best, best_rc = here, None
        for dr, dc in _NEIGHBOURS_8:
            rr, cc = r + dr, c + dc
            if 0 <= rr < h and 0 <= cc < w and cost[rr, cc] < best:
                best, best_rc = cost[rr, cc], (rr, cc)
        if best_rc is None:
            break
        r, c = best_rc
        path.append(best_rc)
    return path
