"""`GridNavigable`: the `Navigable` protocol answered from one `NavGrid` and its motion model.

The embedded simulator (generated houses) and the floor-plan simulator (occupancy maps, GLB floors)
walk the same kind of grid; this mixin holds the answers they share, so both mean the same thing by
an island, a snap or a preview step. A class using it provides ``navgrid`` (the loaded grid) and
``motion`` (its `MotionModel`), and may override `_scene_name` for messages.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from navmem.errors import NavmemError
from navmem.sim.base import Island, Rect

Vec3 = tuple[float, float, float]
ISLAND_PALETTE = np.array([(70, 150, 230), (240, 160, 40), (90, 190, 100), (200, 90, 200), (230, 80, 80)], np.uint8)


class GridNavigable:
    """Navigation answers from ``self.navgrid`` (module doc)."""

    _cached_islands: tuple[int, list[int], list[Island]] | None = None  # (id of the grid, labels, islands)

    def _scene_name(self) -> str:
        return "the scene"

    def _island_table(self) -> tuple[list[int], list[Island]]:
        """The grid labels in protocol order (largest first) and the islands, computed once per grid."""
        grid = self.navgrid  # type: ignore[attr-defined]
        cached = self._cached_islands
        if cached is None or cached[0] != id(grid):
            rows = grid.island_list()
            cached = (id(grid), [r[0] for r in rows],
                      [Island(i, area, radius, point) for i, (_, area, radius, point) in enumerate(rows)])
            self._cached_islands = cached
        return cached[1], cached[2]

    def _label(self, island: int | None) -> int | None:
        """Grid island id of a protocol island index (None: every island)."""
        if island is None:
            return None
        labels, _ = self._island_table()
        if not 0 <= int(island) < len(labels):
            raise NavmemError(f"island {island} out of range: {self._scene_name()} has {len(labels)} island(s)")
        return labels[int(island)]

    def geodesic_distance(self, a: Vec3, b: Vec3 | Sequence[Vec3]) -> float:
        """Shortest walkable distance from a to b (or the nearest of several b); inf if unreachable."""
        return self.navgrid.geodesic_distance(a, b)  # type: ignore[attr-defined]

    def geodesic_distances(self, points: Sequence[Vec3] | np.ndarray, b: Vec3 | Sequence[Vec3]) -> np.ndarray:
        """Distances (N,) from each navigable point to b (or the nearest of several); inf off the map."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        if not len(pts):
            return np.zeros(0)
        return self.navgrid.distances(b, pts[:, 0], pts[:, 2])  # type: ignore[attr-defined]

    def snap(self, p: Vec3, max_distance: float = 1.5) -> Vec3 | None:
        """The nearest navigable point to p, or None when none lies within max_distance."""
        return self.navgrid.snap(p, max_distance)  # type: ignore[attr-defined]

    def is_navigable(self, p: Vec3) -> bool:
        """Whether the grid cell containing p is navigable."""
        return self.navgrid.is_navigable(p)  # type: ignore[attr-defined]

    def sample_navigable(self, rng: np.random.Generator, island: int | None = None,
                         within: Rect | None = None) -> Vec3:
        """A uniform navigable point (of one island, inside a floor rectangle); NavmemError when there is none."""
        label = self._label(island)
        if within is None:
            return self.navgrid.sample_navigable(rng, label)  # type: ignore[attr-defined]
        return self.navgrid.sample_within(rng, within, label)  # type: ignore[attr-defined]

    def navigable_points(self, within: Rect | None = None, island: int | None = None) -> np.ndarray:
        """Centres of the navigable grid cells (of one island, inside a rectangle), row-major (z, then x)."""
        grid = self.navgrid  # type: ignore[attr-defined]
        return grid.cell_centres(grid.cells_within(within, self._label(island)))

    def islands(self) -> list[Island]:
        """The grid's 4-connected navigable regions, largest first."""
        return list(self._island_table()[1])

    def island_of(self, p: Vec3) -> int | None:
        """Index into `islands()` of the region p stands on; None off the navigable map."""
        label = self.navgrid.island_of(p)  # type: ignore[attr-defined]
        return None if label is None else self._island_table()[0].index(label)

    def floor_heights(self) -> list[float]:
        """One floor: the grid's height."""
        return [self.navgrid.floor_y]  # type: ignore[attr-defined]

    def floor_of(self, p: Vec3) -> int:
        """Always 0: a grid is one floor."""
        return 0

    def bounds(self) -> tuple[Vec3, Vec3]:
        """Corners of the navigable cells' extent (both at the floor's height)."""
        grid = self.navgrid  # type: ignore[attr-defined]
        centres = grid.cell_centres(grid.cells_within())
        if not len(centres):
            raise NavmemError(f"{self._scene_name()}: no navigable space")
        half = grid.cell / 2.0
        lo, hi = centres.min(axis=0) - half, centres.max(axis=0) + half
        y = grid.floor_y
        return (float(lo[0]), y, float(lo[2])), (float(hi[0]), y, float(hi[2]))

    def preview_forward(self, position: Vec3, headings: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ends (N, 3) and collision flags (N,) of one forward step per heading under the motion model."""
        motion = self.motion  # type: ignore[attr-defined]
        ends, collided = motion.forward_many(float(position[0]), float(position[2]), np.asarray(headings, dtype=float))
        out = np.empty((len(ends), 3))
        out[:, 0], out[:, 1], out[:, 2] = ends[:, 0], float(position[1]), ends[:, 1]
        return out, collided

    def shortest_path(self, a: Vec3, b: Vec3) -> list[Vec3]:
        """Corner points of a shortest path from a to b; [] if unreachable."""
        return self.navgrid.shortest_path(a, b)  # type: ignore[attr-defined]

    def render_islands(self, px_per_m: float = 40.0) -> np.ndarray:
        """The grid from above, north up, at about `px_per_m`: blocked cells dark, each island in its colour
        (largest first, cycling through `ISLAND_PALETTE`)."""
        grid = self.navgrid  # type: ignore[attr-defined]
        image = np.full(grid.shape + (3,), 40, np.uint8)
        for k, label in enumerate(self._island_table()[0]):
            image[grid.islands == label] = ISLAND_PALETTE[k % len(ISLAND_PALETTE)]
        scale = max(1, int(round(px_per_m * grid.cell)))
        return np.repeat(np.repeat(image, scale, axis=0), scale, axis=1)
