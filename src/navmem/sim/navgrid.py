"""The navigation grid: navigable cells, snapping, islands and geodesic distance.

A scene is rasterised onto a square grid in the floor plane (rows along +z, columns along +x;
`navmem.sim.grid_builders` does it for a house or a top-down map, `navmem.sim.mesh_floors` for a
mesh). A cell is *navigable* when the agent may stand on it; a continuous point is navigable when
the cell containing it is.

Geodesic distances come from fast marching (scikit-fmm) on the navigable cells. The zero
contour is a small circle around the exact continuous source point, so distances to and from
points inside a cell are accurate to a few centimetres, not rounded to cell centres; field
values between cell centres are interpolated bilinearly. A field is symmetric in its use: one
field from a goal gives the distance from every start, so the last few fields are cached.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence

import numpy as np
import skfmm
from scipy import ndimage

from navmem.errors import NavmemError
from navmem.sim.grid_paths import descend, pull_string

Vec3 = tuple[float, float, float]

_FIELD_CACHE_SIZE = 8
_EDGE_EPS = 1e-4  # metres: how far inside a cell a clamped point is placed


class NavGrid:
    """Occupancy and navigability on a regular grid, with geodesic queries (see module doc)."""

    def __init__(
        self,
        navigable: np.ndarray,
        origin: tuple[float, float],
        cell: float,
        agent_radius: float,
        occupied: np.ndarray | None = None,
        floor_y: float = 0.0,
    ) -> None:
        """Wrap a boolean navigable mask whose cell (0, 0) has its lower corner at `origin` (x, z)."""
        if navigable.ndim != 2 or navigable.dtype != bool:
            raise NavmemError(f"navigable mask must be a 2-D bool array, got {navigable.dtype} {navigable.shape}")
        if cell <= 0:
            raise NavmemError(f"grid cell size must be positive, got {cell}")
        self.navigable = navigable
        self.occupied = occupied if occupied is not None else ~navigable
        self.origin = (float(origin[0]), float(origin[1]))
        self.cell = float(cell)
        self.agent_radius = float(agent_radius)
        self.floor_y = float(floor_y)
        self.shape = navigable.shape
        # For every cell, the indices of the nearest navigable cell: snapping is one lookup.
        if navigable.any():
            _, idx = ndimage.distance_transform_edt(~navigable, return_indices=True)
            self._nearest_row = idx[0].astype(np.int32)
            self._nearest_col = idx[1].astype(np.int32)
        else:
            self._nearest_row = self._nearest_col = None
        # 4-connected islands: fast marching propagates along the 4 axis neighbours, so this
        # is exactly the set of cells a field can reach.
        self.islands, self.num_islands = ndimage.label(navigable)
        self._island_sizes = np.bincount(self.islands.ravel(), minlength=self.num_islands + 1)
        self._island_slices = ndimage.find_objects(self.islands)
        self._island_cells: dict[int, np.ndarray] = {}
        self._fields: OrderedDict[tuple, np.ndarray] = OrderedDict()

    def island_list(self) -> list[tuple[int, float, float, Vec3]]:
        """(grid label, area m², radius m, a point on it) per island, largest first.

        The radius is that of the circle around the island's bounding box centre that holds every
        cell (habitat's ``island_radius`` measures its navmesh the same way, from its own polygons).
        """
        out = []
        for label in self.island_order():
            centres = self.cell_centres(self.cells_within(None, label))
            mid = (centres.min(axis=0) + centres.max(axis=0)) / 2.0
            radius = float(np.hypot(centres[:, 0] - mid[0], centres[:, 2] - mid[2]).max()) + self.cell / math.sqrt(2)
            out.append((label, self.island_area(label), radius, tuple(float(v) for v in centres[0])))
        return out  # type: ignore[return-value]

    # ----------------------------------------------------------------- coordinates
    def world_to_cell(self, p: Sequence[float]) -> tuple[int, int]:
        """(row, col) of the cell containing world point p = (x, y, z); may lie outside the grid."""
        row = int(math.floor((p[2] - self.origin[1]) / self.cell))
        return (row, int(math.floor((p[0] - self.origin[0]) / self.cell)))

    def cell_to_world(self, row: int, col: int) -> Vec3:
        """World position of a cell's centre, on the floor."""
        return (self.origin[0] + (col + 0.5) * self.cell, self.floor_y, self.origin[1] + (row + 0.5) * self.cell)

    def in_grid(self, row: int, col: int) -> bool:
        """True when (row, col) is a cell of the grid."""
        return 0 <= row < self.shape[0] and 0 <= col < self.shape[1]

    def navigable_xz(self, xs: np.ndarray, zs: np.ndarray) -> np.ndarray:
        """Vectorised navigability of floor points (arrays of x and z); False off the grid."""
        cols = np.floor((np.asarray(xs) - self.origin[0]) / self.cell).astype(np.int64)
        rows = np.floor((np.asarray(zs) - self.origin[1]) / self.cell).astype(np.int64)
        ok = (rows >= 0) & (rows < self.shape[0]) & (cols >= 0) & (cols < self.shape[1])
        out = np.zeros(rows.shape, dtype=bool)
        out[ok] = self.navigable[rows[ok], cols[ok]]
        return out

    def is_navigable(self, p: Sequence[float]) -> bool:
        """True when the cell containing p is navigable."""
        row, col = self.world_to_cell(p)
        return self.in_grid(row, col) and bool(self.navigable[row, col])

    def segment_clear(self, a: Sequence[float], b: Sequence[float]) -> bool:
        """True when every point of the floor segment a-b is navigable (sampled at half-cell spacing)."""
        length = math.hypot(b[0] - a[0], b[2] - a[2])
        n = int(math.ceil(length / (self.cell / 2))) + 1
        t = np.linspace(0.0, 1.0, n)
        return bool(self.navigable_xz(a[0] + t * (b[0] - a[0]), a[2] + t * (b[2] - a[2])).all())

    # ----------------------------------------------------------------- snapping and islands
    def snap_xz(self, x: float, z: float) -> tuple[float, float] | None:
        """Nearest navigable floor point to (x, z), by the precomputed index; None on an empty grid."""
        if self._nearest_row is None:
            return None
        row = min(max(int(math.floor((z - self.origin[1]) / self.cell)), 0), self.shape[0] - 1)
        col = min(max(int(math.floor((x - self.origin[0]) / self.cell)), 0), self.shape[1] - 1)
        nr, nc = int(self._nearest_row[row, col]), int(self._nearest_col[row, col])
        if nr == row and nc == col and self.navigable[row, col]:
            return (x, z)
        # Clamp into the nearest navigable cell: keeps the coordinate along a wall, so sliding works.
        cx0 = self.origin[0] + nc * self.cell
        cz0 = self.origin[1] + nr * self.cell
        return (min(max(x, cx0 + _EDGE_EPS), cx0 + self.cell - _EDGE_EPS),
                min(max(z, cz0 + _EDGE_EPS), cz0 + self.cell - _EDGE_EPS))

    def snap(self, p: Sequence[float], max_distance: float = 1.5) -> Vec3 | None:
        """The nearest navigable point to p, or None when it is farther than max_distance (in the floor plane)."""
        snapped = self.snap_xz(float(p[0]), float(p[2]))
        if snapped is None or math.hypot(snapped[0] - p[0], snapped[1] - p[2]) > max_distance:
            return None
        return (snapped[0], self.floor_y, snapped[1])

    def island_of(self, p: Sequence[float]) -> int | None:
        """Island id (1..num_islands) of the navigable point p, None if p is not navigable."""
        row, col = self.world_to_cell(p)
        if not self.in_grid(row, col) or not self.navigable[row, col]:
            return None
        return int(self.islands[row, col])

    @property
    def largest_island(self) -> int | None:
        """Id of the island with the most cells (None on an empty grid)."""
        if self.num_islands == 0:
            return None
        return int(np.argmax(self._island_sizes[1:]) + 1)

    def island_area(self, island: int) -> float:
        """Floor area (m²) of an island."""
        return float(self._island_sizes[island]) * self.cell**2

    def sample_navigable(self, rng: np.random.Generator, island: int | None = None) -> Vec3:
        """A uniformly random navigable point (of one island if given); NavmemError when there is none."""
        key = 0 if island is None else int(island)
        cells = self._island_cells.get(key)
        if cells is None:
            mask = self.navigable if island is None else (self.islands == island)
            cells = np.flatnonzero(mask)
            self._island_cells[key] = cells
        if cells.size == 0:
            raise NavmemError(f"no navigable cell to sample (island={island})")
        flat = int(cells[rng.integers(cells.size)])
        row, col = divmod(flat, self.shape[1])
        jx, jz = rng.uniform(_EDGE_EPS, self.cell - _EDGE_EPS, size=2)
        x = self.origin[0] + col * self.cell + float(jx)
        return (x, self.floor_y, self.origin[1] + row * self.cell + float(jz))

    def island_order(self) -> list[int]:
        """Island ids (1..num_islands) largest first; ties in id order, so the first is `largest_island`."""
        sizes = self._island_sizes[1:]
        return [int(i) + 1 for i in sorted(range(self.num_islands), key=lambda i: (-int(sizes[i]), i))]

    def cells_within(self, within: Sequence[float] | None = None, island: int | None = None) -> np.ndarray:
        """Flat (row-major) indices of the navigable cells (of one island) whose centres lie in a floor rectangle."""
        mask = self.navigable if island is None else (self.islands == island)
        if within is not None:
            x0, z0, x1, z1 = (float(v) for v in within)
            xs = self.origin[0] + (np.arange(self.shape[1]) + 0.5) * self.cell
            zs = self.origin[1] + (np.arange(self.shape[0]) + 0.5) * self.cell
            mask = mask & ((zs >= z0) & (zs <= z1))[:, None] & ((xs >= x0) & (xs <= x1))[None, :]
        return np.flatnonzero(mask)

    def cell_centres(self, flat: np.ndarray) -> np.ndarray:
        """(N, 3) world centres (on the floor) of cells given by flat indices."""
        rows, cols = np.divmod(np.asarray(flat, dtype=np.int64), self.shape[1])
        out = np.empty((rows.size, 3))
        out[:, 0] = self.origin[0] + (cols + 0.5) * self.cell
        out[:, 1] = self.floor_y
        out[:, 2] = self.origin[1] + (rows + 0.5) * self.cell
        return out

    def sample_within(self, rng: np.random.Generator, within: Sequence[float], island: int | None = None) -> Vec3:
        """A uniform navigable point of the cells `cells_within` selects; NavmemError when there is none."""
        cells = self.cells_within(within, island)
        if cells.size == 0:
            raise NavmemError(f"no navigable cell to sample in {tuple(within)} (island={island})")
        row, col = divmod(int(cells[int(rng.integers(cells.size))]), self.shape[1])
        jx, jz = rng.uniform(0.01, 0.99, size=2) * self.cell
        return (self.origin[0] + col * self.cell + float(jx), self.floor_y, self.origin[1] + row * self.cell + float(jz))

    # ----------------------------------------------------------------- geodesic distance
    def distance_field(self, sources: Sequence[float] | Sequence[Sequence[float]]) -> np.ndarray:
        """Geodesic distance (m) from the nearest source to every cell centre; inf where unreachable.

        Sources are snapped onto the navigable map first; ones that cannot be snapped within 1.5 m
        are ignored. The array is cached and read-only.
        """
        return self._field_for(sources)[1]

    def distances(
        self, targets: Sequence[float] | Sequence[Sequence[float]], xs: np.ndarray, zs: np.ndarray
    ) -> np.ndarray:
        """Geodesic distances from many floor points (arrays xs, zs) to the nearest target; inf if unreachable."""
        key, field = self._field_for(targets)
        xs, zs = np.asarray(xs, dtype=float), np.asarray(zs, dtype=float)
        out = self.field_at(field, xs, zs)
        # Bilinear interpolation rounds off the cone at a source by up to half a cell; there the
        # straight line is the geodesic (inflation keeps obstacles wider than two cells).
        for sx, sz in key:
            e = np.hypot(xs - sx, zs - sz)
            near = (e < 2 * self.cell) & np.isfinite(out)
            out[near] = np.minimum(out[near], e[near])
        return out

    def _field_for(
        self, sources: Sequence[float] | Sequence[Sequence[float]]
    ) -> tuple[tuple[tuple[float, float], ...], np.ndarray]:
        points = as_points(sources)
        snapped = [s for s in (self.snap(p) for p in points) if s is not None]
        key = tuple(sorted({(round(s[0], 4), round(s[2], 4)) for s in snapped}))
        cached = self._fields.get(key)
        if cached is not None:
            self._fields.move_to_end(key)
            return key, cached
        field = self._march(key)
        field.flags.writeable = False
        self._fields[key] = field
        if len(self._fields) > _FIELD_CACHE_SIZE:
            self._fields.popitem(last=False)
        return key, field

    def _march(self, sources: tuple[tuple[float, float], ...]) -> np.ndarray:
        field = np.full(self.shape, np.inf)
        if not sources:
            return field
        r0 = self.cell  # zero contour radius: wide enough that the source's own cell is inside it
        islands = sorted({int(self.islands[self.world_to_cell((x, 0.0, z))]) for x, z in sources} - {0})
        if not islands:
            return field
        # March only inside the bounding box of the sources' islands: less work on big houses.
        boxes = [self._island_slices[i - 1] for i in islands]
        r_lo, r_hi = min(b[0].start for b in boxes), max(b[0].stop for b in boxes)
        c_lo, c_hi = min(b[1].start for b in boxes), max(b[1].stop for b in boxes)
        sub_islands = self.islands[r_lo:r_hi, c_lo:c_hi]
        reach = sub_islands == islands[0] if len(islands) == 1 else np.isin(sub_islands, islands)
        cx = self.origin[0] + (np.arange(c_lo, c_hi) + 0.5) * self.cell
        cz = self.origin[1] + (np.arange(r_lo, r_hi) + 0.5) * self.cell
        sub_x, sub_z = np.meshgrid(cx, cz)
        euclid = np.full(sub_x.shape, np.inf)
        for x, z in sources:
            euclid = np.minimum(euclid, np.hypot(sub_x - x, sub_z - z))
        phi = np.ma.MaskedArray(euclid - r0, mask=~reach)
        try:
            marched = skfmm.distance(phi, dx=self.cell)
        except ValueError:  # no zero contour: every source cell is masked
            return field
        sub = np.ma.filled(marched, np.inf) + r0
        near = (euclid <= r0) & reach
        sub[near] = euclid[near]  # inside the source circle the straight line is the geodesic
        sub[~reach] = np.inf
        field[r_lo:r_hi, c_lo:c_hi] = sub
        return field

    def field_at(self, field: np.ndarray, xs: np.ndarray, zs: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of a field at floor points, over the finite cell centres around each."""
        fx = (np.asarray(xs, dtype=float) - self.origin[0]) / self.cell - 0.5
        fz = (np.asarray(zs, dtype=float) - self.origin[1]) / self.cell - 0.5
        c0 = np.floor(fx).astype(np.int64)
        r0 = np.floor(fz).astype(np.int64)
        tx, tz = fx - c0, fz - r0
        total = np.zeros(fx.shape)
        weight = np.zeros(fx.shape)
        for dr, dc, w in ((0, 0, (1 - tz) * (1 - tx)), (0, 1, (1 - tz) * tx), (1, 0, tz * (1 - tx)), (1, 1, tz * tx)):
            r, c = r0 + dr, c0 + dc
            ok = (r >= 0) & (r < self.shape[0]) & (c >= 0) & (c < self.shape[1])
            v = np.full(fx.shape, np.inf)
            v[ok] = field[r[ok], c[ok]]
            fin = np.isfinite(v) & (w > 0)
            total[fin] += w[fin] * v[fin]
            weight[fin] += w[fin]
        out = np.full(fx.shape, np.inf)
        has = weight > 1e-9
        out[has] = total[has] / weight[has]
        # A point on an unreachable island must read inf even if a neighbouring centre is finite.
        out[~self.navigable_xz(xs, zs)] = np.inf
        return out

    def geodesic_distance(
        self, a: Sequence[float], b: Sequence[float] | Sequence[Sequence[float]], snap_distance: float = 1.5
    ) -> float:
        """Shortest walkable distance from a to b (or to the nearest of several b); inf if unreachable.

        End points that are not navigable (an object's centre) are snapped within `snap_distance`,
        as Habitat's path finder does; points off the grid or farther away give inf.
        """
        start = self._query_point(a, snap_distance)
        targets = [p for p in (self._query_point(t, snap_distance) for t in as_points(b)) if p is not None]
        if start is None or not targets:
            return math.inf
        return float(self.distances(targets, np.array([start[0]]), np.array([start[2]]))[0])

    def shortest_path(self, a: Sequence[float], b: Sequence[float], snap_distance: float = 1.5) -> list[Vec3]:
        """Corner points of a shortest path from a to b (both ends included); [] if unreachable."""
        start = self._query_point(a, snap_distance)
        goal = self._query_point(b, snap_distance)
        if start is None or goal is None:
            return []
        field = self.distance_field([goal])
        if not math.isfinite(self.distances([goal], np.array([start[0]]), np.array([start[2]]))[0]):
            return []
        return pull_string(self, descend(self, field, start, goal))

    def _query_point(self, p: Sequence[float], snap_distance: float) -> Vec3 | None:
        row, col = self.world_to_cell(p)
        if not self.in_grid(row, col):
            return None
        if self.navigable[row, col]:
            return (float(p[0]), self.floor_y, float(p[2]))
        return self.snap(p, max_distance=snap_distance)


def as_points(value: Sequence[float] | Sequence[Sequence[float]]) -> list[Sequence[float]]:
    """One point or several, as a list of points."""
    if len(value) == 3 and all(isinstance(v, (int, float, np.floating, np.integer)) for v in value):
        return [value]  # type: ignore[list-item]
    return list(value)  # type: ignore[arg-type]
