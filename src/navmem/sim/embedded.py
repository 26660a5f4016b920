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
from collections.abc import Callable, Sequence

import numpy as np

from navmem.episode import Episode
from navmem.errors import NavmemError
from navmem.scene.house import House, seed_from_scene_id
from navmem.sim.base import (
    Action,
    AgentState,
    Observation,
    SceneGraph,
    SimConfig,
    SimulatorFactory,
    quaternion_to_heading,
    wrap_heading,
)
from navmem.sim.follower import ShortestPathFollower
from navmem.sim.grid_builders import grid_from_house
from navmem.sim.grid_navigable import GridNavigable
from navmem.sim.motion import MotionModel
from navmem.sim.navgrid import NavGrid
from navmem.sim.renderer import Renderer

Vec3 = tuple[float, float, float]
RendererFactory = Callable[[House, SimConfig], Renderer]

AGENT_HEIGHT = 1.5  # metres of body the grid keeps clear; above the 1.25 m camera


def _default_renderer(house: House, config: SimConfig) -> Renderer:
    from navmem.sim.renderer import make_renderer

    return make_renderer(house, config)


class EmbeddedSimulator(GridNavigable):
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
        self._navgrid = grid_from_house(
            house, cell=self.config.grid_cell, agent_radius=self.config.agent_radius, agent_height=AGENT_HEIGHT
        )
        self._motion = MotionModel(self._navgrid, self.config.forward_step, self.config.turn_deg)
        self._follower = ShortestPathFollower(self)
        self._graph = None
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

    def _scene_name(self) -> str:
        return f"scene {self._house.scene_id}" if self._house is not None else "the scene"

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
