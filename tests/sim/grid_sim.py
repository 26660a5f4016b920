"""A protocol-only test simulator over hand-made occupancy grids: the proof of the simulator seam.

`GridSim` implements `Simulator` (with its `Navigable` and `SceneSemantics` parts) of
`navmem.sim.base` and nothing else, with its own code throughout: no navmem grid, follower,
motion model or renderer. Its scenes (`grid_scenes.py`) are drawn on a 0.1 m grid, and its floor is at
y = FLOOR_Y, not 0, so code that assumes one floor at height 0 fails on it.

- Navigable: free cells farther than the agent radius from every blocked cell centre.
- Geodesics: Dijkstra (scipy.sparse.csgraph) over navigable cell centres, 8 neighbours (a diagonal
  only when both side cells are navigable), from a virtual source joined to the cells around the
  target by straight-line edges; a point reads min over its 3x3 cells of field + straight line.
- Motion: a forward step that would cross a non-navigable cell does not happen (no sliding).
- Rendering: per image column, a ray marched over the grid to the first blocked cell; the column
  shows that wall or object between floor and ceiling, the floor below and the ceiling above.
  RGB is a flat colour per instance id; depth is z-depth; semantic the instance id (-1 beyond
  max_depth).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Sequence

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from grid_scenes import CEILING_ID, CELL, FLOOR_ID, FLOOR_Y, SNAP, WALL_H, WALL_ID, GridScene, four_rooms
from navmem.errors import NavmemError
from navmem.sim.base import (
    Action,
    AgentState,
    Island,
    Observation,
    SceneGraph,
    SimConfig,
    quaternion_to_heading,
    wrap_heading,
)

Vec3 = tuple[float, float, float]


class GridSim:
    """The protocol-only simulator (see module doc). `scenes`: scene id -> GridScene."""

    def __init__(self, config: SimConfig = SimConfig(), scenes: Sequence[GridScene] | None = None) -> None:
        self.config = config
        self._scenes = {s.scene_id: s for s in (scenes if scenes is not None else [four_rooms()])}
        self._scene: GridScene | None = None
        self._state: AgentState | None = None
        self._fields: dict[tuple, np.ndarray] = {}

    # ------------------------------------------------------------------ loading
    def load_scene(self, scene_id: str) -> None:
        if self._scene is not None and self._scene.scene_id == scene_id:
            return
        if scene_id not in self._scenes:
            raise NavmemError(f"grid sim: unknown scene {scene_id!r}")
        scene = self._scenes[scene_id]
        self._scene, self._fields = scene, {}
        free = scene.ids == 0
        clearance = ndimage.distance_transform_edt(free) * CELL
        self._nav = free & (clearance > self.config.agent_radius)
        self._labels, n = ndimage.label(self._nav)
        sizes = np.bincount(self._labels.ravel(), minlength=n + 1)[1:]
        self._order = [int(i) + 1 for i in sorted(range(n), key=lambda i: (-int(sizes[i]), i))]
        self._graph = self._build_graph()

    def _build_graph(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Edges (from, to, metres) between neighbouring navigable cells, both directions."""
        rows, cols = self._nav.shape
        src, dst, w = [], [], []
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a = np.zeros_like(self._nav)
            r0, r1 = max(0, -dr), rows - max(0, dr)
            c0, c1 = max(0, -dc), cols - max(0, dc)
            ok = self._nav[r0:r1, c0:c1] & self._nav[r0 + dr:r1 + dr, c0 + dc:c1 + dc]
            if dr and dc:  # no corner cutting
                ok &= self._nav[r0 + dr:r1 + dr, c0:c1] & self._nav[r0:r1, c0 + dc:c1 + dc]
            a[r0:r1, c0:c1] = ok
            i = np.flatnonzero(a)
            src.append(i)
            dst.append(i + dr * cols + dc)
            w.append(np.full(i.size, CELL * math.hypot(dr, dc)))
        s, d, ww = np.concatenate(src), np.concatenate(dst), np.concatenate(w)
        return np.r_[s, d], np.r_[d, s], np.r_[ww, ww]

    def _need(self) -> GridScene:
        if self._scene is None:
            raise NavmemError("grid sim: no scene loaded")
        return self._scene

    # ------------------------------------------------------------------ cells
    def _cell(self, p: Sequence[float]) -> tuple[int, int]:
        return int(math.floor(p[2] / CELL)), int(math.floor(p[0] / CELL))

    def _inside(self, r: np.ndarray, c: np.ndarray) -> np.ndarray:
        return (r >= 0) & (r < self._nav.shape[0]) & (c >= 0) & (c < self._nav.shape[1])

    def _centre(self, r: int, c: int) -> Vec3:
        return ((c + 0.5) * CELL, FLOOR_Y, (r + 0.5) * CELL)

    def _nav_xz(self, xs: np.ndarray, zs: np.ndarray) -> np.ndarray:
        r, c = np.floor(zs / CELL).astype(int), np.floor(xs / CELL).astype(int)
        ok = self._inside(r, c)
        out = np.zeros(r.shape, dtype=bool)
        out[ok] = self._nav[r[ok], c[ok]]
        return out

    # ------------------------------------------------------------------ Navigable
    def is_navigable(self, p: Vec3) -> bool:
        self._need()
        return bool(self._nav_xz(np.array([p[0]]), np.array([p[2]]))[0])

    def snap(self, p: Vec3, max_distance: float) -> Vec3 | None:
        self._need()
        if self.is_navigable(p):
            return (float(p[0]), FLOOR_Y, float(p[2]))
        rr, cc = np.nonzero(self._nav)
        xs, zs = (cc + 0.5) * CELL, (rr + 0.5) * CELL
        d = np.hypot(xs - p[0], zs - p[2])
        k = int(np.argmin(d))
        return None if d[k] > max_distance else (float(xs[k]), FLOOR_Y, float(zs[k]))

    def _field(self, targets: list[Vec3]) -> np.ndarray:
        key = tuple(sorted((round(t[0], 4), round(t[2], 4)) for t in targets))
        if key in self._fields:
            return self._fields[key]
        cols = self._nav.shape[1]
        n = self._nav.size
        extra_i, extra_w = [], []
        for tx, tz in key:
            r, c = self._cell((tx, 0.0, tz))
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    rr, cc = r + dr, c + dc
                    if self._inside(np.array(rr), np.array(cc)) and self._nav[rr, cc]:
                        x, _, z = self._centre(rr, cc)
                        extra_i.append(rr * cols + cc)
                        extra_w.append(max(math.hypot(x - tx, z - tz), 1e-9))
        src, dst, w = self._graph
        # Node n is the virtual source; duplicate edges to one cell keep their minimum (csgraph sums
        # duplicates in a csr matrix, so build from the per-cell minimum).
        best: dict[int, float] = {}
        for i, d in zip(extra_i, extra_w):
            best[i] = min(d, best.get(i, math.inf))
        src = np.r_[src, np.full(len(best), n)]
        dst = np.r_[dst, np.array(sorted(best), dtype=np.int64)]
        w = np.r_[w, np.array([best[i] for i in sorted(best)])]
        g = sparse.csr_matrix((w, (src, dst)), shape=(n + 1, n + 1))
        field = csgraph.dijkstra(g, directed=True, indices=n)[:n].reshape(self._nav.shape)
        self._fields[key] = field
        return field

    def _targets(self, b: Vec3 | Sequence[Vec3]) -> list[Vec3]:
        pts = [b] if len(b) == 3 and not isinstance(b[0], (tuple, list, np.ndarray)) else list(b)
        return [s for s in (self.snap(tuple(p), SNAP) for p in pts) if s is not None]  # type: ignore[arg-type]

    def geodesic_distances(self, points: Sequence[Vec3] | np.ndarray, b: Vec3 | Sequence[Vec3]) -> np.ndarray:
        self._need()
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        targets = self._targets(b)
        out = np.full(len(pts), np.inf)
        if not targets or not len(pts):
            return out
        field = self._field(targets)
        r0, c0 = np.floor(pts[:, 2] / CELL).astype(int), np.floor(pts[:, 0] / CELL).astype(int)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                r, c = r0 + dr, c0 + dc
                ok = self._inside(r, c)
                v = np.full(len(pts), np.inf)
                v[ok] = field[r[ok], c[ok]] + np.hypot(pts[ok, 0] - (c[ok] + 0.5) * CELL, pts[ok, 2] - (r[ok] + 0.5) * CELL)
                out = np.minimum(out, v)
        for t in targets:  # in plain view of a target, the straight line
            e = np.hypot(pts[:, 0] - t[0], pts[:, 2] - t[2])
            out = np.where(e < 2 * CELL, np.minimum(out, e), out)
        out[~self._nav_xz(pts[:, 0], pts[:, 2])] = np.inf
        return out

    def geodesic_distance(self, a: Vec3, b: Vec3 | Sequence[Vec3]) -> float:
        start = self.snap(a, SNAP)
        return math.inf if start is None else float(self.geodesic_distances([start], b)[0])

    def sample_navigable(self, rng: np.random.Generator, island: int | None = None, within=None) -> Vec3:  # noqa: ANN001
        pts = self.navigable_points(within, island)
        if not len(pts):
            raise NavmemError("grid sim: nothing navigable to sample")
        p = pts[int(rng.integers(len(pts)))]
        jx, jz = rng.uniform(-0.49, 0.49, size=2) * CELL
        return (float(p[0] + jx), FLOOR_Y, float(p[2] + jz))

    def navigable_points(self, within=None, island: int | None = None) -> np.ndarray:  # noqa: ANN001
        self._need()
        mask = self._nav if island is None else self._labels == self._order[int(island)]
        rr, cc = np.nonzero(mask)
        pts = np.stack([(cc + 0.5) * CELL, np.full(rr.size, FLOOR_Y), (rr + 0.5) * CELL], axis=1)
        if within is not None:
            x0, z0, x1, z1 = within
            pts = pts[(pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 2] >= z0) & (pts[:, 2] <= z1)]
        return pts

    def shortest_path(self, a: Vec3, b: Vec3) -> list[Vec3]:
        start, targets = self.snap(a, SNAP), self._targets(b)
        if start is None or not targets or not math.isfinite(self.geodesic_distance(start, targets[0])):
            return []
        field = self._field(targets)
        r, c = self._cell(start)
        path = [start]
        while field[r, c] > 1.5 * CELL:
            nbrs = [(field[r + dr, c + dc], r + dr, c + dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)
                    if (dr or dc) and self._inside(np.array(r + dr), np.array(c + dc))]
            best = min(nbrs)
            if best[0] >= field[r, c]:
                break
            r, c = best[1], best[2]
            path.append(self._centre(r, c))
        return path + [targets[0]]

    def islands(self) -> list[Island]:
        self._need()
        out = []
        for k, label in enumerate(self._order):
            rr, cc = np.nonzero(self._labels == label)
            mid = ((cc.min() + cc.max() + 1) / 2 * CELL, (rr.min() + rr.max() + 1) / 2 * CELL)
            radius = float(np.hypot((cc + 0.5) * CELL - mid[0], (rr + 0.5) * CELL - mid[1]).max()) + CELL
            out.append(Island(k, rr.size * CELL * CELL, radius, self._centre(int(rr[0]), int(cc[0]))))
        return out

    def island_of(self, p: Vec3) -> int | None:
        if not self.is_navigable(p):
            return None
        r, c = self._cell(p)
        return self._order.index(int(self._labels[r, c]))

    def floor_heights(self) -> list[float]:
        return [FLOOR_Y]

    def floor_of(self, p: Vec3) -> int:
        return 0

    def bounds(self) -> tuple[Vec3, Vec3]:
        rows, cols = self._need().ids.shape
        return (0.0, FLOOR_Y, 0.0), (cols * CELL, FLOOR_Y, rows * CELL)

    # ------------------------------------------------------------------ SceneSemantics
    def scene_graph(self) -> SceneGraph:
        scene = self._need()
        return SceneGraph(scene.scene_id, scene.objects, scene.rooms, (), {})

    def render_topdown(self, paths=(), markers=(), px_per_m: float = 40.0, show_navigable: bool = False,  # noqa: ANN001
                       labels: bool = False) -> np.ndarray:
        ids = self._need().ids
        img = np.where((ids > 0)[..., None], _colour(ids), 255).astype(np.uint8)
        for points, rgb, _ in paths:
            for p in points:
                r, c = self._cell(p)
                if self._inside(np.array(r), np.array(c)):
                    img[r, c] = rgb
        return img

    # ------------------------------------------------------------------ Simulator
    def reset(self, episode) -> Observation:  # noqa: ANN001
        self.load_scene(episode.scene_id)
        state = AgentState(tuple(float(v) for v in episode.start_position), quaternion_to_heading(episode.start_rotation))
        return self.set_state(state)  # type: ignore[arg-type]

    def set_state(self, state: AgentState) -> Observation:
        if not self.is_navigable(state.position):
            raise NavmemError(f"grid sim: {state.position} is off the navigable map")
        self._state = AgentState(tuple(float(v) for v in state.position), wrap_heading(state.heading))  # type: ignore[arg-type]
        return self._observe(False)

    def state(self) -> AgentState:
        if self._state is None:
            raise NavmemError("grid sim: reset first")
        return self._state

    def preview_forward(self, position: Vec3, headings) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
        h = np.asarray(headings, dtype=float)
        step = self.config.forward_step
        t = np.linspace(0.0, 1.0, 9)[None, :]
        tx, tz = position[0] - step * np.sin(h), position[2] - step * np.cos(h)
        clear = self._nav_xz(position[0] + t * (tx - position[0])[:, None], position[2] + t * (tz - position[2])[:, None]).all(axis=1)
        ends = np.stack([np.where(clear, tx, position[0]), np.full(h.size, position[1]), np.where(clear, tz, position[2])], axis=1)
        return ends, ~clear

    def step(self, action: Action) -> Observation:
        act, s = Action.parse(action), self.state()
        turn = math.radians(self.config.turn_deg)
        collided = False
        if act == Action.TURN_LEFT:
            self._state = AgentState(s.position, wrap_heading(s.heading + turn))
        elif act == Action.TURN_RIGHT:
            self._state = AgentState(s.position, wrap_heading(s.heading - turn))
        elif act == Action.MOVE_FORWARD:
            ends, hit = self.preview_forward(s.position, [s.heading])
            self._state = AgentState(tuple(float(v) for v in ends[0]), s.heading)  # type: ignore[arg-type]
            collided = bool(hit[0])
        return self._observe(collided)

    def close(self) -> None:
        self._state = None

    def _observe(self, collided: bool) -> Observation:
        rgb, depth, semantic = self.render(self.state())
        return Observation(rgb=rgb, depth=depth, semantic=semantic, state=self.state(), collided=collided)

    def render(self, state: AgentState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Column ray casting over the grid (module doc)."""
        cfg, ids = self.config, self._need().ids
        w, h = cfg.width, cfg.height
        f = (w / 2.0) / math.tan(math.radians(cfg.hfov_deg) / 2.0)
        xn = (np.arange(w) + 0.5 - w / 2.0) / f
        bearing = state.heading - np.arctan(xn)
        s = np.arange(0.0, cfg.max_depth * math.sqrt(2.0), CELL / 4)
        xs = state.position[0] - np.sin(bearing)[None, :] * s[:, None]
        zs = state.position[2] - np.cos(bearing)[None, :] * s[:, None]
        r, c = np.floor(zs / CELL).astype(int), np.floor(xs / CELL).astype(int)
        ok = self._inside(r, c)
        hit_id = np.zeros(r.shape, dtype=np.int32)
        hit_id[ok] = ids[r[ok], c[ok]]
        hit_id[~ok] = WALL_ID
        first = np.argmax(hit_id > 0, axis=0)
        wall_d = s[first] / np.sqrt(1.0 + xn**2)  # z-depth of the column's wall or object
        col_id = hit_id[first, np.arange(w)]
        yn = -(np.arange(h) + 0.5 - h / 2.0) / f
        y = cfg.camera_height + wall_d[None, :] * yn[:, None]  # height of each pixel's ray at the wall
        depth = np.broadcast_to(wall_d[None, :], (h, w)).copy()
        semantic = np.broadcast_to(col_id[None, :], (h, w)).copy()
        below, above = y < 0.0, y > WALL_H
        with np.errstate(divide="ignore"):
            floor_d = cfg.camera_height / -yn
            ceil_d = (WALL_H - cfg.camera_height) / yn
        depth = np.where(below, floor_d[:, None], np.where(above, ceil_d[:, None], depth))
        semantic = np.where(below, FLOOR_ID, np.where(above, CEILING_ID, semantic))
        far = depth >= cfg.max_depth
        depth = np.where(far, cfg.max_depth, depth).astype(np.float32)
        semantic = np.where(far, -1, semantic).astype(np.int32)
        return _colour(semantic), depth, semantic


def _colour(ids: np.ndarray) -> np.ndarray:
    """A flat colour per instance id (stable across runs): crc32 of the id's digits."""
    table = {int(i): zlib.crc32(str(int(i)).encode()) for i in np.unique(ids)}
    packed = np.vectorize(lambda i: table[int(i)], otypes=[np.uint32])(ids)
    return np.stack([(packed >> s) & 255 for s in (0, 8, 16)], axis=-1).astype(np.uint8)


def grid_sim_factory(config: SimConfig) -> GridSim:
    """A module-level factory (picklable), as generation and evaluation workers need."""
    return GridSim(config)
