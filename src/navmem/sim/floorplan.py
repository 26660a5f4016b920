"""A simulator over a real floor plan: an occupancy map (habitat's top-down navmesh view) or a GLB scene's floor.

`FloorPlanSimulator` answers every navigation question of the `Simulator` protocol (geodesics,
snapping, islands, the motion model with sliding and collisions, the follower) on one `NavGrid`:
`from_map` builds it from an occupancy map (`grid_builders.grid_from_occupancy`), with blank images, so geodesic
tasks (point goals, the oracle, SR/SPL) run on real floor plans without any renderer; `from_mesh`
builds it from a glTF/GLB scene's walkable floor (`navmem.scene.mesh`) and draws RGB, depth and
instance ids with the mesh renderer (`navmem.sim.render_mesh`); where the scene has HM3D or MP3D
annotations beside it (`navmem.scene.semantics`), the semantic output shows their object ids and the
scene graph lists their objects with categories. The scene id is the file's stem unless given; one
simulator holds one floor of one scene.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from navmem.episode import Episode
from navmem.errors import NavmemError
from navmem.scene.house import SceneObject
from navmem.sim.base import (
    Action,
    AgentState,
    Observation,
    SceneGraph,
    SimConfig,
    quaternion_to_heading,
    wrap_heading,
)
from navmem.sim.follower import ShortestPathFollower
from navmem.sim.grid_builders import grid_from_occupancy
from navmem.sim.grid_navigable import GridNavigable
from navmem.sim.motion import MotionModel
from navmem.sim.navgrid import NavGrid

Vec3 = tuple[float, float, float]
MAX_MAP_CELLS = 50_000_000  # a 7 km x 7 km floor at 1 m, or 700 m square at 0.1 m: beyond any building


def load_occupancy(path: Path) -> np.ndarray:
    """A 2-D boolean map from a ``.npy`` file; NavmemError naming the file when it is not one."""
    path = Path(path)
    if not path.is_file():
        raise NavmemError(f"{path}: no such occupancy map")
    try:
        mask = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise NavmemError(f"{path}: not a .npy array ({exc})") from None
    if mask.ndim != 2 or mask.size > MAX_MAP_CELLS:
        raise NavmemError(f"{path}: an occupancy map must be a 2-D array of at most {MAX_MAP_CELLS} cells, "
                          f"got shape {mask.shape}")
    return mask


class FloorPlanSimulator(GridNavigable):
    """The `Simulator` protocol on one floor plan (module doc)."""

    def __init__(self, grid: NavGrid, scene_id: str, config: SimConfig = SimConfig(), renderer: Any = None,
                 scene_floors: Sequence[float] = (), objects: Sequence[SceneObject] = ()) -> None:
        """`grid` the floor's navigation grid, `scene_id` what episodes on it name, `renderer` None for blank images,
        `scene_floors` the heights of every walkable floor of the scene file (this one among them; default: it alone),
        `objects` the scene's annotated objects (none for a bare map or mesh)."""
        self.config = config
        self.objects = tuple(objects)
        self.renderer = renderer
        self.scene_floors = list(scene_floors) or [grid.floor_y]
        self.scene_id = str(scene_id)
        self.navgrid = grid
        self.motion = MotionModel(grid, config.forward_step, config.turn_deg)
        self.follower = ShortestPathFollower(self)
        self._state: AgentState | None = None
        self.collisions = 0
        self.steps = 0

    @staticmethod
    def from_map(path: Path, cell_size: float, config: SimConfig = SimConfig(), origin: tuple[float, float] = (0.0, 0.0),
                 scene_id: str | None = None) -> FloorPlanSimulator:
        """The simulator of the occupancy map at `path` (``.npy``), `cell_size` metres per cell."""
        mask = load_occupancy(Path(path))
        grid = grid_from_occupancy(mask, cell_size, origin, agent_radius=config.agent_radius)
        if grid.num_islands == 0:
            raise NavmemError(f"{path}: the map has no navigable region")
        name = scene_id if scene_id is not None else Path(path).name.removesuffix(".npy")
        return FloorPlanSimulator(grid, name, config)

    @staticmethod
    def from_mesh(path: Path, config: SimConfig = SimConfig(), floor: int = 0, render: bool = True,
                  scene_id: str | None = None) -> FloorPlanSimulator:
        """The simulator of floor `floor` (0 = lowest) of a glTF/GLB scene or habitat stage config."""
        from navmem.scene.mesh import load_mesh_scene
        from navmem.scene.semantics import load_scene_semantics
        from navmem.sim.mesh_floors import walkable_floors

        scene = load_mesh_scene(Path(path))
        semantics = load_scene_semantics(Path(path))
        floors = walkable_floors(scene, cell=config.grid_cell, agent_radius=config.agent_radius)
        if not 0 <= int(floor) < len(floors):
            raise NavmemError(f"{path}: floor {floor} does not exist (the scene has {len(floors)} walkable floors)")
        renderer = None
        if render:
            from navmem.sim.render_mesh import MeshRenderer

            renderer = MeshRenderer(scene, config, semantic=semantics.mesh if semantics else None)
        return FloorPlanSimulator(floors[int(floor)], scene_id or scene.scene_id, config, renderer,
                                  scene_floors=[g.floor_y for g in floors],
                                  objects=semantics.scene_objects() if semantics else ())

    # ----------------------------------------------------------------- scene
    def load_scene(self, scene_id: str) -> None:
        """A floor-plan simulator holds one scene: a no-op for its own id, NavmemError for any other."""
        if scene_id != self.scene_id:
            raise NavmemError(f"this floor plan is {self.scene_id!r}; it cannot load {scene_id!r}")

    def scene_graph(self) -> SceneGraph:
        """The scene's annotated objects (none for a bare floor plan); no rooms or doors."""
        return SceneGraph(self.scene_id, self.objects, (), (), {"backend": "floorplan", "cell_size": self.navgrid.cell})

    def render_topdown(self, paths: Sequence = (), markers: Sequence = (), px_per_m: float = 40.0,
                       show_navigable: bool = False, labels: bool = False) -> np.ndarray | None:
        """The navigable cells from above (white on grey), north up, at about `px_per_m`; paths and markers drawn."""
        from navmem.scene.topdown import draw_overlays

        scale = max(1, int(round(px_per_m * self.navgrid.cell)))
        image = np.where(self.navgrid.navigable[..., None], np.uint8(235), np.uint8(90)).repeat(3, axis=2)
        image = np.repeat(np.repeat(image, scale, axis=0), scale, axis=1)
        origin, px = self.navgrid.origin, scale / self.navgrid.cell
        return draw_overlays(image, lambda x, z: ((x - origin[0]) * px, (z - origin[1]) * px), paths, markers)

    # ----------------------------------------------------------------- episodes and motion
    def reset(self, episode: Episode) -> Observation:
        """Place the agent at the episode's start (the episode must be on this floor plan)."""
        if episode.scene_id != self.scene_id:
            raise NavmemError(f"episode {episode.episode_id} is in scene {episode.scene_id!r}, this floor plan is "
                              f"{self.scene_id!r}")
        if not self.navgrid.is_navigable(episode.start_position):
            raise NavmemError(f"episode {episode.episode_id}: start {tuple(episode.start_position)} is off the map")
        x, y, z = (float(v) for v in episode.start_position)
        self._state = AgentState((x, y, z), wrap_heading(quaternion_to_heading(episode.start_rotation)))
        self.collisions = self.steps = 0
        return self._observe(False)

    def step(self, action: Action | int | str) -> Observation:
        """One action under the motion model (STOP does not move)."""
        self._state, collided = self.motion.step(self.state(), Action.parse(action))
        self.steps += 1
        self.collisions += int(collided)
        return self._observe(collided)

    def set_state(self, state: AgentState, check: bool = True) -> Observation:
        """Teleport the agent; NavmemError off the map unless check=False."""
        if check and not self.navgrid.is_navigable(state.position):
            raise NavmemError(f"set_state: position {tuple(state.position)} is off the map of {self.scene_id}")
        self._state = AgentState(tuple(float(v) for v in state.position), wrap_heading(state.heading))  # type: ignore[arg-type]
        return self._observe(False)

    def state(self) -> AgentState:
        """The current agent state."""
        if self._state is None:
            raise NavmemError("the simulator has no agent yet: call reset(episode) first")
        return self._state

    def _observe(self, collided: bool) -> Observation:
        if self.renderer is not None:
            rgb, depth, semantic = self.renderer.render(self.state())
        else:  # fresh arrays: a caller may keep or change what it got
            h, w = self.config.height, self.config.width
            rgb, depth, semantic = np.zeros((h, w, 3), np.uint8), np.zeros((h, w), np.float32), np.full((h, w), -1, np.int32)
        return Observation(rgb=rgb, depth=depth, semantic=semantic, state=self.state(), collided=collided,
                           info={"collisions": self.collisions, "steps": self.steps})

    def _scene_name(self) -> str:
        return f"floor plan {self.scene_id}"

    def close(self) -> None:
        """Release the renderer, if any (safe twice)."""
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
