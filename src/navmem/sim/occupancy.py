"""An agent-side occupancy map built from depth and pose, its frontiers, and a planner over it.

This is the perception-and-planning half of the classical modular baseline (`FrontierAgent`):

* **Back-projection** (`navmem.sim.camera.backproject`). Each depth pixel (u, v) is lifted with the
  pinhole intrinsics of `SimConfig` (horizontal FOV `hfov_deg`, square pixels so the vertical focal
  length equals the horizontal one, pixel centres at i + 0.5, z-depth along the optical axis, camera at
  `camera_height`) into the world frame of `sim/base.py` (forward = (-sin h, 0, -cos h),
  right = (cos h, 0, -sin h), y up).
* **Occupancy.** A world-fixed 2-D grid centred on the episode start. A point whose height lies in the
  agent's body range (`obstacle_min_height`, `obstacle_max_height`) marks its cell OCCUPIED; cells along
  the ray to every floor point and every body-range point are FREE; the rest stays UNKNOWN. OCCUPIED is
  sticky and wins over FREE: a ray can pass *over* a low table on its way to the floor behind it, and the
  table's own top pixels then mark it. Points above the body range (ceiling, upper walls) and pixels with
  no hit (depth at `max_depth`) add nothing, because their rays say nothing about the body range.
  Because there is no camera pitch, every pixel of one image column shares one bearing on the floor
  plan, so free space is traced once per column up to the farthest informative point of that column.
* **Frontiers.** Traversable cells (FREE and farther than the inflation radius from any OCCUPIED cell)
  with an UNKNOWN 4-neighbour; clusters smaller than `min_frontier_cells` are ignored as noise.
* **Planning** (`navmem.sim.map_planning`). Fast marching (scikit-fmm) from a set of target cells over a cost map, on the crop of
  the grid that holds what is known (plus a margin), then steepest descent from the agent's cell to a
  look-ahead waypoint. Unknown cells may be allowed at a higher cost (optimistic planning towards a goal
  seen in the distance); obstacles inflated by the agent radius are never entered. A plan reuses the
  last field while the map changed only beyond the path's reach (`navmem.sim.field_reuse`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from navmem.sim.base import AgentState, SimConfig
from navmem.sim.camera import backproject, camera_focal
from navmem.sim.field_reuse import FieldInputs, FieldMemo
from navmem.sim.map_planning import CostField, Plan, cost_to_targets

UNKNOWN = np.int8(0)
FREE = np.int8(1)
OCCUPIED = np.int8(2)

@dataclass(frozen=True)
class MapConfig:
    """Geometry of the agent's map."""

    cell: float = 0.05  # metres per cell (0.1 narrows 0.9 m doorways to a cell or two after inflation)
    extent: float = 48.0  # side of the square map in metres, centred on the episode start
    obstacle_min_height: float = 0.1  # points lower than this are floor
    obstacle_max_height: float = 1.5  # points higher than this are above the agent's body
    sight_band: tuple[float, float] = (1.6, 2.05)  # points in this band mark "tall" cells that block sight
    inflation: float = 0.2  # agent radius plus a safety margin, metres
    stride: int = 2  # integrate every stride-th pixel in each direction (columns are always all traced)
    min_frontier_cells: int = 3


class OccupancyMap:
    """A world-fixed UNKNOWN / FREE / OCCUPIED grid (see the module docstring)."""

    def __init__(self, center: tuple[float, float, float], sim_config: SimConfig, config: MapConfig = MapConfig()):
        self.config = config
        self.sim_config = sim_config
        self.size = int(math.ceil(config.extent / config.cell))
        self.origin = (center[0] - config.extent / 2.0, center[2] - config.extent / 2.0)  # world (x, z) of cell (0, 0)
        self.grid = np.zeros((self.size, self.size), dtype=np.int8)
        # Cells where something taller than the camera was seen (walls, wardrobes): they block sight.
        # The band stops below door headers and ceilings, which hang over free floor.
        self.tall = np.zeros((self.size, self.size), dtype=bool)
        self._bumps: list[tuple[int, int]] = []  # cells made obstacles by `mark_occupied`
        self._traversable: np.ndarray | None = None  # caches, dropped whenever the grid changes
        self._blocked: dict[float, np.ndarray] = {}
        # `plan` reuses its last field while the map changes only beyond the path (`field_reuse`);
        # False marches at every call (the reference the tests compare against)
        self.reuse_fields = True
        self.reused_fields = 0  # plans answered from a kept field
        self._fields = FieldMemo()

    # --- coordinates -------------------------------------------------------------------------
    def world_to_cell(self, x: float | np.ndarray, z: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) indices of world floor points; row follows +z, col follows +x (may lie off the map)."""
        col = np.floor((np.asarray(x) - self.origin[0]) / self.config.cell).astype(np.int64)
        row = np.floor((np.asarray(z) - self.origin[1]) / self.config.cell).astype(np.int64)
        return row, col

    def cell_to_world(self, row: int, col: int) -> tuple[float, float]:
        """World (x, z) of a cell's centre."""
        return (self.origin[0] + (col + 0.5) * self.config.cell, self.origin[1] + (row + 0.5) * self.config.cell)

    def inside(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        """Mask of indices that lie on the map."""
        return (row >= 0) & (row < self.size) & (col >= 0) & (col < self.size)

    # --- integration ---------------------------------------------------------------------------
    def integrate(self, depth: np.ndarray, state: AgentState) -> None:
        """Add one depth image seen from `state` (see the module docstring for the rules)."""
        cfg, sc = self.config, self.sim_config
        h, w = depth.shape
        f = camera_focal(sc)
        valid = depth < sc.max_depth * 0.999  # no hit reads as max_depth: no information
        # Heights of every pixel: camera height plus the vertical offset of its ray at that depth.
        yn = -(np.arange(h) + 0.5 - h / 2.0) / f
        height = sc.camera_height + depth * yn[:, None]
        floor = valid & (height < cfg.obstacle_min_height)
        body = valid & (height >= cfg.obstacle_min_height) & (height <= cfg.obstacle_max_height)

        # Free space: one trace per column up to its farthest floor or body-range point.
        xn = (np.arange(w) + 0.5 - w / 2.0) / f
        horiz = depth * np.sqrt(1.0 + xn**2)[None, :]  # horizontal range of each pixel's point
        reach_floor = np.where(floor, horiz, 0.0).max(axis=0)
        reach_body = np.where(body, horiz - cfg.cell, 0.0).max(axis=0)  # stop short of the obstacle
        reach = np.maximum(reach_floor, reach_body)
        bearing = state.heading - np.arctan(xn)  # columns to the right turn the bearing clockwise
        step = cfg.cell * 0.5
        s = np.arange(0.0, float(reach.max()) + step, step)
        if s.size:
            use = s[:, None] <= reach[None, :]
            px, _, pz = state.position
            xs = px - np.sin(bearing)[None, :] * s[:, None]
            zs = pz - np.cos(bearing)[None, :] * s[:, None]
            self._mark(xs[use], zs[use], FREE)
        # Floor points themselves are free, body-range points occupied (occupied wins).
        pts = backproject(depth, state, sc, stride=cfg.stride)
        sub = (slice(0, h, cfg.stride), slice(0, w, cfg.stride))
        fl = floor[sub].reshape(-1)
        bd = body[sub].reshape(-1)
        self._mark(pts[fl, 0], pts[fl, 2], FREE)
        self._mark(pts[bd, 0], pts[bd, 2], OCCUPIED)
        hs = pts[:, 1] - state.position[1]  # height above the agent's floor
        tl = (hs > cfg.sight_band[0]) & (hs < cfg.sight_band[1]) & valid[sub].reshape(-1)
        row, col = self.world_to_cell(pts[tl, 0], pts[tl, 2])
        keep = self.inside(row, col)
        self.tall[row[keep], col[keep]] = True
        self.mark_free_disc(state.position, self.sim_config.agent_radius)
        self.invalidate()

    def mark_free_disc(self, position: tuple[float, float, float], radius: float) -> None:
        """The agent stands here, so its footprint is free (unless something was seen inside it)."""
        r = int(math.ceil(radius / self.config.cell))
        row, col = self.world_to_cell(position[0], position[2])
        rr, cc = np.mgrid[row - r: row + r + 1, col - r: col + r + 1]
        keep = self.inside(rr, cc) & ((rr - row) ** 2 + (cc - col) ** 2 <= r * r)
        patch = self.grid[rr[keep], cc[keep]]
        self.grid[rr[keep], cc[keep]] = np.where(patch == UNKNOWN, FREE, patch)
        self.invalidate()

    def mark_occupied(self, x: float, z: float) -> None:
        """Mark one world point as an obstacle (e.g. where the agent bumped into something).

        The cell is remembered as a bump: `forget_bumps` clears them, so marks of guessed obstacles
        do not pile up in doorways over a long episode.
        """
        row, col = self.world_to_cell(np.array([x]), np.array([z]))
        if bool(self.inside(row, col)[0]) and self.grid[int(row[0]), int(col[0])] != OCCUPIED:
            self._bumps.append((int(row[0]), int(col[0])))
        self._mark(np.array([x]), np.array([z]), OCCUPIED)
        self.invalidate()

    def forget_bumps(self) -> None:
        """Return every cell `mark_occupied` made an obstacle to unknown (seen surfaces stay)."""
        for row, col in self._bumps:
            if self.grid[row, col] == OCCUPIED:
                self.grid[row, col] = UNKNOWN
        self._bumps = []
        self.invalidate()

    def invalidate(self) -> None:
        """Drop the cached masks; call after editing `grid` directly."""
        self._traversable = None
        self._blocked = {}

    def _mark(self, xs: np.ndarray, zs: np.ndarray, value: np.int8) -> None:
        row, col = self.world_to_cell(xs, zs)
        keep = self.inside(row, col)
        row, col = row[keep], col[keep]
        if value == OCCUPIED:
            self.grid[row, col] = OCCUPIED
        else:
            cur = self.grid[row, col]
            self.grid[row, col] = np.where(cur == UNKNOWN, FREE, cur)

    # --- derived masks ---------------------------------------------------------------------------
    def blocked(self, inflation: float | None = None) -> np.ndarray:
        """Cells within the inflation radius (default `config.inflation`) of an obstacle.

        The agent's centre may not enter them. Computed on the known crop only: obstacles exist
        only where something was seen.
        """
        radius = self.config.inflation if inflation is None else float(inflation)
        cached = self._blocked.get(radius)
        if cached is not None:
            return cached
        out = np.zeros(self.grid.shape, dtype=bool)
        rs, cs = self.known_bbox(margin=int(math.ceil(radius / self.config.cell)) + 2)
        occ = self.grid[rs, cs] == OCCUPIED
        if occ.any():
            out[rs, cs] = ndimage.distance_transform_edt(~occ) * self.config.cell <= radius
        self._blocked[radius] = out
        return out

    def traversable(self) -> np.ndarray:
        """Known-free cells the agent's centre may occupy (cached until the map changes)."""
        if self._traversable is None:
            self._traversable = (self.grid == FREE) & ~self.blocked()
        return self._traversable

    def frontiers(self) -> np.ndarray:
        """Frontier cells of this map (see `frontier_mask`), computed on the known crop."""
        out = np.zeros(self.grid.shape, dtype=bool)
        rs, cs = self.known_bbox(margin=2)
        out[rs, cs] = frontier_mask(self.grid[rs, cs], self.traversable()[rs, cs], self.config.min_frontier_cells)
        return out

    def frontier_centres(self) -> list[tuple[float, float]]:
        """One world (x, z) per 8-connected frontier cluster: its cell nearest the cluster's centroid.

        The candidate frontiers of a decision (the frontier data pipeline snaps them onto the
        simulator's grid; an agent with only its map uses them as they are), in label order.
        """
        labels, n = ndimage.label(self.frontiers(), structure=np.ones((3, 3), dtype=bool))
        out: list[tuple[float, float]] = []
        for k, sl in enumerate(ndimage.find_objects(labels), start=1):
            rows, cols = np.nonzero(labels[sl] == k)
            rows, cols = rows + sl[0].start, cols + sl[1].start
            i = int(np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2))
            out.append(self.cell_to_world(int(rows[i]), int(cols[i])))
        return out

    def known_bbox(self, margin: int = 10) -> tuple[slice, slice]:
        """Row and column slices covering every non-UNKNOWN cell plus a margin (the planning crop)."""
        known = self.grid != UNKNOWN
        rows = np.flatnonzero(known.any(axis=1))
        cols = np.flatnonzero(known.any(axis=0))
        if rows.size == 0:
            return slice(0, self.size), slice(0, self.size)
        return (
            slice(max(0, rows[0] - margin), min(self.size, rows[-1] + margin + 1)),
            slice(max(0, cols[0] - margin), min(self.size, cols[-1] + margin + 1)),
        )

    # --- planning ------------------------------------------------------------------------------
    def cost_field(
        self, position: tuple[float, float, float], allow_unknown: bool = True, inflation: float | None = None
    ) -> CostField | None:
        """Path cost from the agent to every cell of the known crop; None when the agent is off the map.

        Passable cells: known-free (and, with `allow_unknown`, unknown at twice the cost: optimistic
        planning) outside the obstacles inflated by `inflation` (default `config.inflation`). The agent's own footprint is always passable, so a
        slide that left it inside the inflation band cannot strand the planner.
        """
        inputs = self._field_inputs(position, allow_unknown, inflation)
        return None if inputs is None else self._march(inputs)

    def _field_inputs(
        self, position: tuple[float, float, float], allow_unknown: bool, inflation: float | None = None
    ) -> FieldInputs | None:
        """The crop, passable and slow masks and agent cell that `cost_field` marches over (None: off the map)."""
        row, col = self.world_to_cell(position[0], position[2])
        row, col = int(row), int(col)
        if not (0 <= row < self.size and 0 <= col < self.size):
            return None
        rs, cs = self.known_bbox(margin=8)
        rs = slice(min(rs.start, row), max(rs.stop, row + 1))
        cs = slice(min(cs.start, col), max(cs.stop, col + 1))
        grid = self.grid[rs, cs]
        passable = (grid == FREE) | ((grid == UNKNOWN) & allow_unknown)
        passable &= ~self.blocked(inflation)[rs, cs]
        r0, c0 = row - rs.start, col - cs.start
        rad = int(math.ceil(self.sim_config.agent_radius / self.config.cell))
        rr, cc = np.mgrid[r0 - rad: r0 + rad + 1, c0 - rad: c0 + rad + 1]
        keep = (rr >= 0) & (rr < grid.shape[0]) & (cc >= 0) & (cc < grid.shape[1])
        keep &= (rr - r0) ** 2 + (cc - c0) ** 2 <= rad * rad
        passable[rr[keep], cc[keep]] |= grid[rr[keep], cc[keep]] != OCCUPIED
        slow = (grid == UNKNOWN) if allow_unknown else None
        return FieldInputs(rs, cs, passable, slow, (row, col))

    def _march(self, inputs: FieldInputs) -> CostField:
        """Fast marching from the agent's cell over `inputs` (`cost_field`)."""
        source = np.zeros_like(inputs.passable)
        source[inputs.agent[0] - inputs.rs.start, inputs.agent[1] - inputs.cs.start] = True
        cost = cost_to_targets(inputs.passable, source, self.config.cell, slow=inputs.slow)
        return CostField(cost, inputs.rs, inputs.cs, inputs.agent, self)

    def plan(
        self,
        position: tuple[float, float, float],
        targets: np.ndarray,
        allow_unknown: bool = False,
        lookahead: float = 0.6,
    ) -> Plan | None:
        """The cheapest path from `position` to the nearest target cell (full-size mask); None if unreachable.

        With `reuse_fields` (the default) the last field of the same mode is reused while the map
        changed only beyond the path's reach (`navmem.sim.field_reuse`): the same plan, without
        marching again.
        """
        if not targets.any():
            return None
        inputs = self._field_inputs(position, allow_unknown)
        if inputs is None:
            return None
        if self.reuse_fields:
            kept, bound = self._fields.reusable(allow_unknown, inputs)
            target = None if kept is None else kept.nearest(targets)
            if kept is not None and target is not None and kept.cost_at(target) < bound:
                self.reused_fields += 1
                return kept.plan_to(target, lookahead)
        field = self._march(inputs)
        self._fields.store(allow_unknown, inputs, field)
        target = field.nearest(targets)
        return None if target is None else field.plan_to(target, lookahead)

    def standing_cell(
        self,
        field: CostField,
        x: float,
        z: float,
        max_distance: float,
        ignore: np.ndarray,
        sight_points: np.ndarray | None = None,
        chunk: int = 256,
    ) -> tuple[int, int] | None:
        """The reachable traversable cell nearest to world point (x, z) with a clear line of sight.

        The sight line runs to the nearest of `sight_points` (N, 2: the object's observed points),
        or to (x, z) itself. Tall cells (`tall`: walls, wardrobes) block it except those in `ignore`
        (the object's own cells), so a cell behind a wall never counts as standing next to the
        object, while one across a desk from a monitor does. Reachable: finite cost in `field`,
        which rules out free-looking pockets inside furniture.
        """
        row, col = self.world_to_cell(x, z)
        pad = int(math.ceil(max_distance / self.config.cell))
        rs = slice(max(0, int(row) - pad), min(self.size, int(row) + pad + 1))
        cs = slice(max(0, int(col) - pad), min(self.size, int(col) + pad + 1))
        if rs.start >= rs.stop or cs.start >= cs.stop:
            return None
        rr, cc = np.nonzero(self.traversable()[rs, cs])
        rr, cc = rr + rs.start, cc + cs.start
        reach = np.isfinite(field.at(rr, cc))
        rr, cc = rr[reach], cc[reach]
        d2 = (rr - row) ** 2 + (cc - col) ** 2
        close = d2 * self.config.cell**2 <= max_distance**2
        order = np.argsort(d2[close], kind="stable")
        rr, cc = rr[close][order], cc[close][order]
        if sight_points is None or len(sight_points) == 0:
            sight_points = np.array([[x, z]])
        prow, pcol = self.world_to_cell(sight_points[:, 0], sight_points[:, 1])
        n = int(math.ceil(2.0 * max_distance / (self.config.cell * 0.5))) + 2
        t = np.linspace(0.0, 1.0, n)[None, :]
        # Nearest first, a chunk at a time: usually the first chunk already has a clear cell.
        for start in range(0, rr.size, chunk):
            r, c = rr[start: start + chunk], cc[start: start + chunk]
            near = np.argmin((r[:, None] - prow[None, :]) ** 2 + (c[:, None] - pcol[None, :]) ** 2, axis=1)
            tr, tc = prow[near].astype(float), pcol[near].astype(float)
            # Sample every candidate's sight line at half-cell spacing.
            sr = np.clip(np.floor(r[:, None] + 0.5 + t * (tr[:, None] - r[:, None])).astype(np.int64), 0, self.size - 1)
            sc = np.clip(np.floor(c[:, None] + 0.5 + t * (tc[:, None] - c[:, None])).astype(np.int64), 0, self.size - 1)
            clear = ~(self.tall[sr, sc] & ~ignore[sr, sc]).any(axis=1)
            if clear.any():
                i = int(np.argmax(clear))
                return int(r[i]), int(c[i])
        return None

    def disc_targets(self, points_xz: np.ndarray, radius: float) -> np.ndarray:
        """Mask of cells within `radius` metres of any of the world points (N, 2)."""
        out = np.zeros(self.grid.shape, dtype=bool)
        if len(points_xz) == 0:
            return out
        row, col = self.world_to_cell(points_xz[:, 0], points_xz[:, 1])
        keep = self.inside(row, col)
        row, col = row[keep], col[keep]
        if row.size == 0:
            return out
        pad = int(math.ceil(radius / self.config.cell)) + 1
        rs = slice(max(0, row.min() - pad), min(self.size, row.max() + pad + 1))
        cs = slice(max(0, col.min() - pad), min(self.size, col.max() + pad + 1))
        seed = np.ones((rs.stop - rs.start, cs.stop - cs.start), dtype=bool)
        seed[row - rs.start, col - cs.start] = False
        out[rs, cs] = ndimage.distance_transform_edt(seed) * self.config.cell <= radius
        return out


def frontier_mask(grid: np.ndarray, traversable: np.ndarray, min_cells: int = 1) -> np.ndarray:
    """Traversable cells with an UNKNOWN 4-neighbour, in 8-connected clusters of at least `min_cells`."""
    unknown = grid == UNKNOWN
    near_unknown = np.zeros_like(unknown)
    near_unknown[1:, :] |= unknown[:-1, :]
    near_unknown[:-1, :] |= unknown[1:, :]
    near_unknown[:, 1:] |= unknown[:, :-1]
    near_unknown[:, :-1] |= unknown[:, 1:]
    front = traversable & near_unknown
    if min_cells > 1 and front.any():
        labels, n = ndimage.label(front, structure=np.ones((3, 3), dtype=bool))
        sizes = np.bincount(labels.ravel(), minlength=n + 1)
        keep = sizes >= min_cells
        keep[0] = False
        front = keep[labels]
    return front
