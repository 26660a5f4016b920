"""The embedded simulator: procedural houses, a navigation grid, motion and a renderer in one process.

`EmbeddedSimulator` implements the `Simulator` protocol of `sim/base.py` (its `Navigable` and
`SceneSemantics` parts included); `embedded_factory(config)` is the picklable `SimulatorFactory`
that generation and evaluation workers call. `reset(episode)` loads
the episode's house when its scene id differs from the loaded one: the house given to the
constructor when its id matches, else the generator rebuilds it from the seed in the id. It
then builds the grid and the renderer and places the agent at the start. Each `step` applies
the motion model (sliding along walls, counting collisions) and renders.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence

import numpy as np

from navmem.errors import NavmemError
from navmem.scene.house import House, seed_from_scene_id
from navmem.sim.base import (
    Action,
    AgentState,
    Island,
    Observation,
    Rect,
    SceneGraph,
    SimConfig,
    SimulatorFactory,
    quaternion_to_heading,
    wrap_heading,
)
from navmem.sim.follower import ShortestPathFollower
from navmem.sim.motion import MotionModel
from navmem.sim.navgrid import NavGrid
from navmem.sim.renderer import Renderer
from navmem.tasks.episode import Episode

Vec3 = tuple[float, float, float]
RendererFactory = Callable[[House, SimConfig], Renderer]

AGENT_HEIGHT = 1.5  # metres of body the grid keeps clear; above the 1.25 m camera


def _default_renderer(house: House, config: SimConfig) -> Renderer:
    from navmem.sim.renderer import make_renderer

    return make_renderer(house, config)


class EmbeddedSimulator:
    """A `Simulator` over navmem's generated houses (see module doc)."""

    def __init__(
        self,
        config: SimConfig = SimConfig(),
        house: House | None = None,
        renderer_factory: RendererFactory | None = None,
    ) -> None:
        """Settings, an optional preloaded house, and how to make a renderer (default: make_renderer)."""
        self.config = config
        self._given = house
        self._make_renderer = renderer_factory or _default_renderer
        self._house: House | None = None
        self._navgrid: NavGrid | None = None
        self._renderer: Renderer | None = None
        self._motion: MotionModel | None = None
        self._follower: ShortestPathFollower | None = None
        self._graph: SceneGraph | None = None
        self._island_labels: list[int] = []  # grid island id of each protocol island index
        self._islands: list[Island] | None = None
        self._state: AgentState | None = None
        self.collisions = 0  # collisions since the last reset
        self.steps = 0  # actions since the last reset
        if house is not None:
            self._load(house)

    # ----------------------------------------------------------------- scene loading
    def _load(self, house: House) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._house = house
        self._navgrid = NavGrid.from_house(
            house, cell=self.config.grid_cell, agent_radius=self.config.agent_radius, agent_height=AGENT_HEIGHT
        )
        self._motion = MotionModel(self._navgrid, self.config.forward_step, self.config.turn_deg)
        self._follower = ShortestPathFollower(self)
        self._graph = None
        self._islands = None
        self._island_labels = self._navgrid.island_order()
        self._renderer = self._make_renderer(house, self.config)

    def load_scene(self, scene_id: str) -> House:
        """Make `scene_id` the loaded house (no-op when it already is) and return it."""
        if self._house is not None and self._house.scene_id == scene_id:
            return self._house
        if self._given is not None and self._given.scene_id == scene_id:
            self._load(self._given)
        else:
            from navmem.scene.generate import generate_house

            self._load(generate_house(seed_from_scene_id(scene_id)))
        assert self._house is not None
        return self._house

    # ----------------------------------------------------------------- the Simulator protocol
    def reset(self, episode: Episode) -> Observation:
        """Load the episode's house if needed and place the agent at its start."""
        house = self.load_scene(episode.scene_id)
        if self._renderer is None:  # closed earlier: reopen for the same house
            self._renderer = self._make_renderer(house, self.config)
        heading = quaternion_to_heading(episode.start_rotation)
        start = episode.start_position
        if not self.navgrid.is_navigable(start):
            raise NavmemError(
                f"episode {episode.episode_id}: start position {tuple(start)} is off the navigable map "
                f"of {episode.scene_id}"
            )
        self.collisions = 0
        self.steps = 0
        self._state = AgentState((float(start[0]), float(start[1]), float(start[2])), wrap_heading(heading))
        return self._observe(collided=False)

    def step(self, action: Action | int | str) -> Observation:
        """Apply one action (an Action, its number or name) and observe; STOP does not move."""
        act = Action.parse(action)
        state = self._require_state()
        assert self._motion is not None
        self._state, collided = self._motion.step(state, act)
        self.steps += 1
        self.collisions += int(collided)
        return self._observe(collided=collided)

    def set_state(self, state: AgentState, check: bool = True) -> Observation:
        """Teleport the agent and observe; NavmemError for an off-map position unless check=False."""
        if self._house is None:
            raise NavmemError("set_state before any scene is loaded: call reset(episode) first")
        if check and not self.navgrid.is_navigable(state.position):
            raise NavmemError(f"set_state: position {tuple(state.position)} is off the navigable map "
                              f"of {self._house.scene_id}")
        x, y, z = (float(v) for v in state.position)
        self._state = AgentState((x, y, z), wrap_heading(state.heading))
        return self._observe(collided=False)

    def state(self) -> AgentState:
        """The current agent state."""
        return self._require_state()

    def geodesic_distance(self, a: Vec3, b: Vec3 | Sequence[Vec3]) -> float:
        """Shortest walkable distance from a to b (or the nearest of several b); inf if unreachable."""
        return self.navgrid.geodesic_distance(a, b)

    def geodesic_distances(self, points: Sequence[Vec3] | np.ndarray, b: Vec3 | Sequence[Vec3]) -> np.ndarray:
        """Distances (N,) from each navigable point to b (or the nearest of several); inf off the map."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        if not len(pts):
            return np.zeros(0)
        return self.navgrid.distances(b, pts[:, 0], pts[:, 2])

    def snap(self, p: Vec3, max_distance: float = 1.5) -> Vec3 | None:
        """The nearest navigable point to p, or None when none lies within max_distance."""
        return self.navgrid.snap(p, max_distance)

    def is_navigable(self, p: Vec3) -> bool:
        """Whether the grid cell containing p is navigable."""
        return self.navgrid.is_navigable(p)

    def sample_navigable(self, rng: np.random.Generator, island: int | None = None,
                         within: Rect | None = None) -> Vec3:
        """A uniform navigable point (of one island, inside a floor rectangle); NavmemError when there is none."""
        label = self._label(island)
        if within is None:
            return self.navgrid.sample_navigable(rng, label)
        return self.navgrid.sample_within(rng, within, label)

    def navigable_points(self, within: Rect | None = None, island: int | None = None) -> np.ndarray:
        """Centres of the navigable grid cells (of one island, inside a rectangle), row-major (z, then x)."""
        return self.navgrid.cell_centres(self.navgrid.cells_within(within, self._label(island)))

    def islands(self) -> list[Island]:
        """The grid's 4-connected navigable regions, largest first."""
        if self._islands is None:
            grid, out = self.navgrid, []
            for index, label in enumerate(self._island_labels):
                cells = grid.cells_within(None, label)
                centres = grid.cell_centres(cells)
                mid = (centres.min(axis=0) + centres.max(axis=0)) / 2.0
                radius = float(np.hypot(centres[:, 0] - mid[0], centres[:, 2] - mid[2]).max()) + grid.cell / math.sqrt(2)
                point = tuple(float(v) for v in centres[0])
                out.append(Island(index, grid.island_area(label), radius, point))  # type: ignore[arg-type]
            self._islands = out
        return list(self._islands)

    def island_of(self, p: Vec3) -> int | None:
        """Index into `islands()` of the region p stands on; None off the navigable map."""
        label = self.navgrid.island_of(p)
        return None if label is None else self._island_labels.index(label)

    def floor_heights(self) -> list[float]:
        """One floor: a generated house's grid height."""
        return [self.navgrid.floor_y]

    def floor_of(self, p: Vec3) -> int:
        """Always 0: generated houses have one floor."""
        return 0

    def bounds(self) -> tuple[Vec3, Vec3]:
        """Corners of the navigable cells' extent (both at the floor's height)."""
        centres = self.navgrid.cell_centres(self.navgrid.cells_within())
        if not len(centres):
            raise NavmemError(f"scene {self.house.scene_id}: no navigable space")
        half = self.navgrid.cell / 2.0
        lo, hi = centres.min(axis=0) - half, centres.max(axis=0) + half
        y = self.navgrid.floor_y
        return (float(lo[0]), y, float(lo[2])), (float(hi[0]), y, float(hi[2]))

    def scene_graph(self) -> SceneGraph:
        """The loaded house's objects, rooms and doors."""
        if self._graph is None:
            house = self.house
            self._graph = SceneGraph(house.scene_id, house.objects, house.rooms, house.doors,
                                     {"generator_version": house.generator.get("version")})
        return self._graph

    def render_topdown(self, paths: Sequence = (), markers: Sequence = (), px_per_m: float = 40.0,
                       show_navigable: bool = False, labels: bool = False) -> np.ndarray:
        """The house's top-down map (`scene.topdown.render_topdown`) with paths and markers."""
        from navmem.scene.topdown import render_topdown

        grid = self.navgrid
        navigable = (grid.navigable, grid.origin, grid.cell) if show_navigable else None
        return render_topdown(self.house, paths=list(paths), markers=list(markers), px_per_m=px_per_m,
                              navigable=navigable, labels=labels)

    def preview_forward(self, position: Vec3, headings: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ends (N, 3) and collision flags (N,) of one forward step per heading under the motion model."""
        ends, collided = self.motion.forward_many(float(position[0]), float(position[2]), np.asarray(headings, dtype=float))
        out = np.empty((len(ends), 3))
        out[:, 0], out[:, 1], out[:, 2] = ends[:, 0], float(position[1]), ends[:, 1]
        return out, collided

    def shortest_path(self, a: Vec3, b: Vec3) -> list[Vec3]:
        """Corner points of a shortest path from a to b; [] if unreachable."""
        return self.navgrid.shortest_path(a, b)

    def close(self) -> None:
        """Release the renderer (safe to call twice)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ----------------------------------------------------------------- properties
    @property
    def house(self) -> House:
        """The loaded house."""
        if self._house is None:
            raise NavmemError("no scene loaded: call reset(episode) first")
        return self._house

    @property
    def navgrid(self) -> NavGrid:
        """The loaded house's navigation grid."""
        if self._navgrid is None:
            raise NavmemError("no scene loaded: call reset(episode) first")
        return self._navgrid

    @property
    def follower(self) -> ShortestPathFollower:
        """A shortest-path follower on this simulator (code outside sim/ builds its own from the protocol)."""
        if self._follower is None:
            raise NavmemError("no scene loaded: call reset(episode) first")
        return self._follower

    @property
    def motion(self) -> MotionModel:
        """The motion model of the loaded house."""
        if self._motion is None:
            raise NavmemError("no scene loaded: call reset(episode) first")
        return self._motion

    # ----------------------------------------------------------------- internals
    def _label(self, island: int | None) -> int | None:
        """Grid island id of a protocol island index (None: every island)."""
        if island is None:
            return None
        labels = self._island_labels if self._navgrid is not None else self.navgrid.island_order()
        if not 0 <= int(island) < len(labels):
            raise NavmemError(f"island {island} out of range: the scene has {len(labels)} island(s)")
        return labels[int(island)]

    def _require_state(self) -> AgentState:
        if self._state is None:
            raise NavmemError("the simulator has no agent yet: call reset(episode) first")
        return self._state

    def _observe(self, collided: bool) -> Observation:
        state = self._require_state()
        if self._renderer is None:
            raise NavmemError("the simulator is closed: call reset(episode) to reopen it")
        rgb, depth, semantic = self._renderer.render(state)
        return Observation(
            rgb=rgb, depth=depth, semantic=semantic, state=state, collided=collided,
            info={"collisions": self.collisions, "steps": self.steps},
        )


def embedded_factory(config: SimConfig, house: House | None = None) -> SimulatorFactory:
    """A picklable factory of embedded simulators with these settings.

    No scene is loaded, except `house` when given (a house built with non-default generator
    settings, which its scene id alone would not rebuild).
    """
    return functools.partial(EmbeddedSimulator, config, house)


class _NoRenderer:
    """A renderer for simulators that only answer navigation and scene questions (preflight checks)."""

    def render(self, state: AgentState):  # noqa: ANN201 (the Renderer signature)
        raise NavmemError("this simulator was built without a renderer (navigation_factory): it cannot observe")

    def close(self) -> None:
        """Nothing to release."""


def _no_renderer(house: House, config: SimConfig) -> _NoRenderer:
    return _NoRenderer()


def navigation_factory(config: SimConfig) -> SimulatorFactory:
    """Like `embedded_factory`, but its simulators build no renderer: grids and scene graphs only, fast."""
    return functools.partial(EmbeddedSimulator, config, None, _no_renderer)
