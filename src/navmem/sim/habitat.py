"""The habitat-sim backend: navmem's `Simulator` protocol on ``habitat_sim`` (imported only when used).

habitat-sim has no Linux wheel on PyPI; install it with conda (``conda install habitat-sim -c
conda-forge -c aihabitat``, headless: ``habitat-sim headless``), then ``pip install -e .`` in the
same environment. Everything else in navmem runs without it.

Mapping: navmem's `SimConfig` becomes one agent (``radius`` = ``agent_radius``, body height 1.5 m)
with RGB, depth and semantic ``CameraSensorSpec``s at ``camera_height`` and ``hfov_deg``, and the
four actions ``stop`` (no motion), ``move_forward`` (``forward_step``, 0.25 m by default),
``turn_left`` and ``turn_right`` (``turn_deg``, 15 deg). Geodesics, snapping, islands and random
points come from ``sim.pathfinder``; a MOVE_FORWARD preview is ``pathfinder.try_step`` (what
habitat's own motion does: slide along the navmesh edge), a collision being a step that ends short.
Rotations: navmem's [x, y, z, w] coefficients are habitat's ``quat_from_coeffs`` order.
Semantic observations are habitat's instance ids; scene graphs are empty until the semantic
annotation reader arrives (GLB/HM3D semantics, a later part of the real-scenes work).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from navmem.episode import Episode
from navmem.errors import NavmemError
from navmem.sim.base import (
    Action,
    AgentState,
    Island,
    Observation,
    Rect,
    SceneGraph,
    SimConfig,
    forward_vector,
    heading_to_quaternion,
    quaternion_to_heading,
    wrap_heading,
)
from navmem.sim.navgrid import as_points

Vec3 = tuple[float, float, float]
AGENT_HEIGHT = 1.5
ACTION_NAMES = {Action.MOVE_FORWARD: "move_forward", Action.TURN_LEFT: "turn_left", Action.TURN_RIGHT: "turn_right"}
LATTICE = 0.1  # metres between `navigable_points`, from pathfinder.get_topdown_view
SNAP_DISTANCE = 1.5


def import_habitat() -> Any:
    """The ``habitat_sim`` module, or a NavmemError that says how to install it."""
    try:
        return importlib.import_module("habitat_sim")
    except ImportError:
        raise NavmemError("the habitat backend needs habitat-sim, which has no PyPI wheel: "
                          "conda install habitat-sim -c conda-forge -c aihabitat (see navmem.sim.habitat)") from None


def habitat_configuration(hs: Any, scene_id: str, config: SimConfig) -> Any:
    """habitat_sim.Configuration of one agent with RGB/depth/semantic cameras and navmem's four actions."""
    backend = hs.SimulatorConfiguration()
    backend.scene_id = scene_id
    backend.enable_physics = False
    sensors = []
    for uuid, kind in (("rgb", hs.SensorType.COLOR), ("depth", hs.SensorType.DEPTH),
                       ("semantic", hs.SensorType.SEMANTIC)):
        spec = hs.CameraSensorSpec()
        spec.uuid, spec.sensor_type = uuid, kind
        spec.resolution = [int(config.height), int(config.width)]
        spec.position = [0.0, float(config.camera_height), 0.0]
        spec.hfov = float(config.hfov_deg)
        sensors.append(spec)
    agent = hs.agent.AgentConfiguration()
    agent.height, agent.radius = AGENT_HEIGHT, float(config.agent_radius)
    agent.sensor_specifications = sensors
    agent.action_space = {
        "move_forward": hs.agent.ActionSpec("move_forward", hs.agent.ActuationSpec(amount=float(config.forward_step))),
        "turn_left": hs.agent.ActionSpec("turn_left", hs.agent.ActuationSpec(amount=float(config.turn_deg))),
        "turn_right": hs.agent.ActionSpec("turn_right", hs.agent.ActuationSpec(amount=float(config.turn_deg))),
    }
    return hs.Configuration(backend, [agent])


def _vec(p: Any) -> Vec3:
    return (float(p[0]), float(p[1]), float(p[2]))


class HabitatSimulator:
    """The `Simulator` protocol on habitat-sim (module doc)."""

    def __init__(self, config: SimConfig = SimConfig(), habitat: Any = None) -> None:
        """`habitat`: the habitat_sim module (default: imported now; tests pass a stand-in)."""
        self.config = config
        self.hs = habitat if habitat is not None else import_habitat()
        self._sim: Any = None
        self._scene: str | None = None
        self._islands: list[Island] | None = None
        self._island_ids: list[int] = []
        self.collisions = 0
        self.steps = 0

    # ----------------------------------------------------------------- scene
    def load_scene(self, scene_id: str) -> None:
        """Open `scene_id` (a habitat scene path or dataset scene id); a no-op when it is loaded."""
        if scene_id == self._scene and self._sim is not None:
            return
        cfg = habitat_configuration(self.hs, scene_id, self.config)
        if self._sim is None:
            self._sim = self.hs.Simulator(cfg)
        else:
            self._sim.reconfigure(cfg)
        if not self._sim.pathfinder.is_loaded:
            raise NavmemError(f"scene {scene_id}: habitat-sim loaded no navmesh (bake one, or give its .navmesh)")
        self._scene, self._islands = scene_id, None

    @property
    def sim(self) -> Any:
        """The habitat_sim.Simulator (NavmemError before any scene)."""
        if self._sim is None:
            raise NavmemError("no scene loaded: call reset(episode) first")
        return self._sim

    @property
    def pathfinder(self) -> Any:
        """habitat's PathFinder of the loaded scene."""
        return self.sim.pathfinder

    def scene_graph(self) -> SceneGraph:
        """No objects yet (module doc); the scene id and backend name."""
        return SceneGraph(str(self._scene), (), (), (), {"backend": "habitat-sim"})

    def render_topdown(self, paths: Sequence = (), markers: Sequence = (), px_per_m: float = 40.0,
                       show_navigable: bool = False, labels: bool = False) -> np.ndarray | None:
        """The navmesh from above at the agent's floor (habitat's get_topdown_view), paths and markers drawn."""
        from navmem.scene.topdown import draw_overlays

        lo, _ = self.pathfinder.get_bounds()
        mpp = 1.0 / float(px_per_m)
        y = self.state().position[1] if self._has_agent() else float(lo[1])
        mask = np.asarray(self.pathfinder.get_topdown_view(mpp, y), dtype=bool)
        image = np.where(mask[..., None], np.uint8(235), np.uint8(90)).repeat(3, axis=2)
        return draw_overlays(image, lambda x, z: ((x - lo[0]) / mpp, (z - lo[2]) / mpp), paths, markers)

    # ----------------------------------------------------------------- agent
    def reset(self, episode: Episode) -> Observation:
        """Load the episode's scene and place the agent at its start."""
        self.load_scene(episode.scene_id)
        if not self.pathfinder.is_navigable(np.asarray(episode.start_position, dtype=np.float32)):
            raise NavmemError(f"episode {episode.episode_id}: start {tuple(episode.start_position)} is off the navmesh")
        self.collisions = self.steps = 0
        self._place(episode.start_position, episode.start_rotation)
        return self._observe(self.sim.get_sensor_observations(), False)

    def _place(self, position: Sequence[float], rotation: Sequence[float]) -> None:
        state = self.hs.AgentState()
        state.position = np.asarray(position, dtype=np.float32)
        state.rotation = self.hs.utils.common.quat_from_coeffs(np.asarray(rotation, dtype=np.float64))
        self.sim.get_agent(0).set_state(state)

    def _has_agent(self) -> bool:
        return self._sim is not None and self._scene is not None

    def step(self, action: Action | int | str) -> Observation:
        """One action; STOP does not move (habitat's STOP ends episodes in habitat-lab, not in the simulator)."""
        act = Action.parse(action)
        self.steps += 1
        if act == Action.STOP:
            return self._observe(self.sim.get_sensor_observations(), False)
        observations = self.sim.step(ACTION_NAMES[act])
        collided = bool(getattr(self.sim, "previous_step_collided", False))
        self.collisions += int(collided)
        return self._observe(observations, collided)

    def set_state(self, state: AgentState, check: bool = True) -> Observation:
        """Teleport the agent; NavmemError off the navmesh unless check=False."""
        if check and not self.is_navigable(state.position):
            raise NavmemError(f"set_state: position {tuple(state.position)} is off the navmesh of {self._scene}")
        self._place(state.position, heading_to_quaternion(state.heading))
        return self._observe(self.sim.get_sensor_observations(), False)

    def state(self) -> AgentState:
        """The agent's position and heading (yaw about +y)."""
        s = self.sim.get_agent(0).get_state()
        coeffs = self.hs.utils.common.quat_to_coeffs(s.rotation)
        return AgentState(_vec(s.position), wrap_heading(quaternion_to_heading(list(coeffs))))

    def _observe(self, observations: dict, collided: bool) -> Observation:
        rgb = np.asarray(observations["rgb"])[..., :3].astype(np.uint8)
        depth = np.minimum(np.asarray(observations["depth"], dtype=np.float32), self.config.max_depth)
        semantic = np.asarray(observations["semantic"]).astype(np.int32)
        return Observation(rgb=rgb, depth=depth, semantic=semantic, state=self.state(), collided=collided,
                           info={"collisions": self.collisions, "steps": self.steps})

    def preview_forward(self, position: Vec3, headings: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ends and collision flags of one forward step per heading (``pathfinder.try_step``)."""
        start = np.asarray(position, dtype=np.float32)
        ends, hits = [], []
        for h in np.asarray(headings, dtype=float):
            target = start + self.config.forward_step * forward_vector(float(h)).astype(np.float32)
            end = np.asarray(self.pathfinder.try_step(start, target), dtype=float)
            ends.append(end)
            hits.append(bool(np.linalg.norm(end[[0, 2]] - target[[0, 2]]) > 1e-3))
        return np.asarray(ends).reshape(-1, 3), np.asarray(hits, dtype=bool)

    # ----------------------------------------------------------------- navigation
    def _snapped(self, p: Sequence[float]) -> np.ndarray | None:
        q = np.asarray(p, dtype=np.float32)
        if self.pathfinder.is_navigable(q):
            return q
        s = self.snap(_vec(q), SNAP_DISTANCE)
        return None if s is None else np.asarray(s, dtype=np.float32)

    def geodesic_distance(self, a: Vec3, b: Vec3 | Sequence[Vec3]) -> float:
        """habitat's (multi-goal) shortest path length; inf when unreachable."""
        targets = as_points(b)
        start = self._snapped(a)
        ends = [e for e in (self._snapped(t) for t in targets) if e is not None]
        if start is None or not ends:
            return math.inf
        path = self.hs.MultiGoalShortestPath()
        path.requested_start = start
        path.requested_ends = ends
        if not self.pathfinder.find_path(path):
            return math.inf
        return float(path.geodesic_distance)

    def geodesic_distances(self, points: Sequence[Vec3] | np.ndarray, b: Vec3 | Sequence[Vec3]) -> np.ndarray:
        """One `geodesic_distance` per point."""
        return np.array([self.geodesic_distance(_vec(p), b) for p in np.asarray(points, dtype=float).reshape(-1, 3)])

    def shortest_path(self, a: Vec3, b: Vec3) -> list[Vec3]:
        """The path's points ([] when unreachable)."""
        path = self.hs.ShortestPath()
        path.requested_start = np.asarray(a, dtype=np.float32)
        path.requested_end = np.asarray(b, dtype=np.float32)
        return [_vec(p) for p in path.points] if self.pathfinder.find_path(path) else []

    def snap(self, p: Vec3, max_distance: float = SNAP_DISTANCE) -> Vec3 | None:
        """``pathfinder.snap_point``, kept when within `max_distance`."""
        q = np.asarray(self.pathfinder.snap_point(np.asarray(p, dtype=np.float32)), dtype=float)
        if not np.all(np.isfinite(q)) or np.linalg.norm(q - np.asarray(p, dtype=float)) > max_distance:
            return None
        return _vec(q)

    def is_navigable(self, p: Vec3) -> bool:
        """``pathfinder.is_navigable``."""
        return bool(self.pathfinder.is_navigable(np.asarray(p, dtype=np.float32)))

    def sample_navigable(self, rng: np.random.Generator, island: int | None = None, within: Rect | None = None) -> Vec3:
        """A random navmesh point drawn by habitat's own sampler, seeded from `rng` (so runs repeat)."""
        self.pathfinder.seed(int(rng.integers(2**31 - 1)))
        index = -1 if island is None else self._island_id(island)
        for _ in range(1000):
            p = _vec(self.pathfinder.get_random_navigable_point(island_index=index))
            if within is None or (within[0] <= p[0] <= within[2] and within[1] <= p[2] <= within[3]):
                return p
        raise NavmemError(f"no navigable point found in {within} on {self._scene}")

    def navigable_points(self, within: Rect | None = None, island: int | None = None) -> np.ndarray:
        """Cell centres of habitat's top-down navmesh view at the lowest floor, every `LATTICE` metres."""
        lo, _ = self.pathfinder.get_bounds()
        mask = np.asarray(self.pathfinder.get_topdown_view(LATTICE, float(lo[1])), dtype=bool)
        rows, cols = np.nonzero(mask)
        pts = np.stack([lo[0] + (cols + 0.5) * LATTICE, np.full(len(rows), float(lo[1])),
                        lo[2] + (rows + 0.5) * LATTICE], axis=1)
        if within is not None:
            keep = (pts[:, 0] >= within[0]) & (pts[:, 0] <= within[2]) & (pts[:, 2] >= within[1]) & (pts[:, 2] <= within[3])
            pts = pts[keep]
        if island is not None:
            want = self._island_id(island)
            pts = pts[[self.pathfinder.get_island(p.astype(np.float32)) == want for p in pts]]
        return pts

    def islands(self) -> list[Island]:
        """habitat's navmesh islands (``island_area``, ``island_radius``), largest first."""
        if self._islands is None:
            found = []
            for i in range(int(self.pathfinder.num_islands)):
                point = _vec(self.pathfinder.get_random_navigable_point(island_index=i))
                found.append((float(self.pathfinder.island_area(i)), i,
                              float(self.pathfinder.island_radius(np.asarray(point, dtype=np.float32))), point))
            found.sort(key=lambda t: (-t[0], t[1]))
            self._island_ids = [i for _, i, _, _ in found]
            self._islands = [Island(k, area, radius, point) for k, (area, _, radius, point) in enumerate(found)]
        return list(self._islands)

    def _island_id(self, index: int) -> int:
        self.islands()
        if not 0 <= int(index) < len(self._island_ids):
            raise NavmemError(f"island {index} out of range: the navmesh has {len(self._island_ids)} island(s)")
        return self._island_ids[int(index)]

    def island_of(self, p: Vec3) -> int | None:
        """Index into `islands()` of the island p stands on."""
        if not self.is_navigable(p):
            return None
        self.islands()
        return self._island_ids.index(int(self.pathfinder.get_island(np.asarray(p, dtype=np.float32))))

    def floor_heights(self) -> list[float]:
        """One floor per distinct island height (rounded to 0.5 m), lowest first."""
        heights = sorted({round(i.point[1] * 2) / 2 for i in self.islands()})
        return heights or [0.0]

    def floor_of(self, p: Vec3) -> int:
        """The floor nearest below p."""
        heights = self.floor_heights()
        below = [k for k, h in enumerate(heights) if h <= p[1] + 0.25]
        return below[-1] if below else 0

    def bounds(self) -> tuple[Vec3, Vec3]:
        """``pathfinder.get_bounds``."""
        lo, hi = self.pathfinder.get_bounds()
        return _vec(lo), _vec(hi)

    def close(self) -> None:
        """Close habitat's simulator (safe twice)."""
        if self._sim is not None:
            self._sim.close()
            self._sim, self._scene = None, None
