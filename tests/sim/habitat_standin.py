"""A stand-in for the ``habitat_sim`` module: the API surface navmem's backend calls, on a real floor plan.

Class and attribute names follow habitat-sim 0.3 (``SimulatorConfiguration``, ``CameraSensorSpec``,
``agent.AgentConfiguration`` / ``ActionSpec`` / ``ActuationSpec``, ``Configuration``, ``Simulator``
with ``pathfinder``, ``get_agent``, ``step``, ``previous_step_collided``, ``ShortestPath``,
``MultiGoalShortestPath``, ``utils.common.quat_from_coeffs``). The "navmesh" is an occupancy map
``.npy`` (the scene id) at 0.1 m, navigated with navmem's own grid, so geodesics are real. Images
are blank. Quaternions are (w, x, y, z) tuples, as numpy-quaternion orders them.
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from navmem.sim.grid_builders import grid_from_occupancy
from navmem.sim.navgrid import NavGrid

CELL = 0.1


class SensorType:
    COLOR, DEPTH, SEMANTIC = "color", "depth", "semantic"


@dataclass
class SimulatorConfiguration:
    scene_id: str = ""
    enable_physics: bool = True


@dataclass
class CameraSensorSpec:
    uuid: str = ""
    sensor_type: str = SensorType.COLOR
    resolution: list = field(default_factory=lambda: [128, 128])
    position: list = field(default_factory=lambda: [0.0, 1.5, 0.0])
    hfov: float = 90.0


@dataclass
class ActuationSpec:
    amount: float = 0.0


@dataclass
class ActionSpec:
    name: str
    actuation: ActuationSpec


@dataclass
class AgentConfiguration:
    height: float = 1.5
    radius: float = 0.1
    sensor_specifications: list = field(default_factory=list)
    action_space: dict = field(default_factory=dict)


@dataclass
class Configuration:
    sim_cfg: SimulatorConfiguration
    agents: list


@dataclass
class AgentState:
    position: Any = field(default_factory=lambda: np.zeros(3, np.float32))
    rotation: Any = (1.0, 0.0, 0.0, 0.0)


def quat_from_coeffs(c: Any) -> tuple[float, float, float, float]:
    x, y, z, w = (float(v) for v in c)
    return (w, x, y, z)


def quat_to_coeffs(q: Any) -> np.ndarray:
    w, x, y, z = q
    return np.array([x, y, z, w])


class ShortestPath:
    def __init__(self) -> None:
        self.requested_start = None
        self.requested_end = None
        self.points: list = []
        self.geodesic_distance = math.inf


class MultiGoalShortestPath(ShortestPath):
    def __init__(self) -> None:
        super().__init__()
        self.requested_ends: list = []


class PathFinder:
    def __init__(self, grid: NavGrid) -> None:
        self.grid = grid
        self.is_loaded = True
        self._rng = np.random.default_rng(0)
        self._islands = grid.island_list()

    def seed(self, s: int) -> None:
        self._rng = np.random.default_rng(int(s))

    def is_navigable(self, p: Any) -> bool:
        return bool(self.grid.is_navigable(p))

    def snap_point(self, p: Any) -> np.ndarray:
        s = self.grid.snap(p, 100.0)
        return np.full(3, np.nan, np.float32) if s is None else np.asarray(s, np.float32)

    def find_path(self, path: ShortestPath) -> bool:
        ends = getattr(path, "requested_ends", None) or [path.requested_end]
        d = self.grid.geodesic_distance(tuple(path.requested_start), [tuple(e) for e in ends])
        path.geodesic_distance = float(d)
        if not math.isfinite(d):
            return False
        best = min(ends, key=lambda e: self.grid.geodesic_distance(tuple(path.requested_start), tuple(e)))
        path.points = [np.asarray(p, np.float32) for p in self.grid.shortest_path(tuple(path.requested_start), tuple(best))]
        return True

    def try_step(self, start: Any, end: Any) -> np.ndarray:
        a, b = np.asarray(start, float), np.asarray(end, float)
        last = a
        for t in np.linspace(0.0, 1.0, 26)[1:]:
            p = a + t * (b - a)
            if not self.grid.is_navigable(p):
                break
            last = p
        return last.astype(np.float32)

    @property
    def num_islands(self) -> int:
        return len(self._islands)

    def _label(self, index: int) -> int:
        return self._islands[index][0]

    def island_area(self, index: int) -> float:
        return float(self._islands[index][1])

    def island_radius(self, point: Any) -> float:
        label = self.grid.island_of(point)
        return next(r for lab, _, r, _ in self._islands if lab == label)

    def get_island(self, point: Any) -> int:
        label = self.grid.island_of(point)
        return next(k for k, (lab, *_rest) in enumerate(self._islands) if lab == label)

    def get_random_navigable_point(self, island_index: int = -1) -> np.ndarray:
        label = None if island_index < 0 else self._label(island_index)
        return np.asarray(self.grid.sample_navigable(self._rng, label), np.float32)

    def get_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = self.grid.cell_centres(self.grid.cells_within())
        return pts.min(0).astype(np.float32) - CELL / 2, pts.max(0).astype(np.float32) + CELL / 2

    def get_topdown_view(self, meters_per_pixel: float, height: float) -> np.ndarray:
        lo, hi = self.get_bounds()
        cols = int(math.ceil((hi[0] - lo[0]) / meters_per_pixel))
        rows = int(math.ceil((hi[2] - lo[2]) / meters_per_pixel))
        xs = lo[0] + (np.arange(cols) + 0.5) * meters_per_pixel
        zs = lo[2] + (np.arange(rows) + 0.5) * meters_per_pixel
        gx, gz = np.meshgrid(xs, zs)
        return self.grid.navigable_xz(gx, gz)


class Agent:
    def __init__(self) -> None:
        self.state = AgentState()

    def set_state(self, state: AgentState) -> None:
        self.state = AgentState(np.asarray(state.position, np.float32), tuple(state.rotation))

    def get_state(self) -> AgentState:
        return AgentState(self.state.position.copy(), self.state.rotation)


class Simulator:
    def __init__(self, cfg: Configuration) -> None:
        self.reconfigure(cfg)

    def reconfigure(self, cfg: Configuration) -> None:
        self.cfg = cfg
        mask = np.load(cfg.sim_cfg.scene_id)
        self.pathfinder = PathFinder(grid_from_occupancy(mask, CELL, agent_radius=cfg.agents[0].radius))
        self.agent = Agent()
        self.previous_step_collided = False
        self.closed = False

    def get_agent(self, index: int) -> Agent:
        assert index == 0
        return self.agent

    def get_sensor_observations(self) -> dict[str, np.ndarray]:
        out = {}
        for spec in self.cfg.agents[0].sensor_specifications:
            h, w = spec.resolution
            out[spec.uuid] = {"color": np.zeros((h, w, 4), np.uint8), "depth": np.zeros((h, w), np.float32),
                              "semantic": np.zeros((h, w), np.uint32)}[spec.sensor_type]
        return out

    def step(self, name: str) -> dict[str, np.ndarray]:
        spec = self.cfg.agents[0].action_space[name]
        w, x, y, z = self.agent.state.rotation
        heading = 2.0 * math.atan2(y, w)
        self.previous_step_collided = False
        if name == "move_forward":
            p = self.agent.state.position
            target = p + spec.actuation.amount * np.array([-math.sin(heading), 0.0, -math.cos(heading)], np.float32)
            end = self.pathfinder.try_step(p, target)
            self.previous_step_collided = bool(np.linalg.norm(end - target) > 1e-3)
            self.agent.state.position = end
        else:
            heading += math.radians(spec.actuation.amount) * (1 if name == "turn_left" else -1)
            self.agent.state.rotation = (math.cos(heading / 2), 0.0, math.sin(heading / 2), 0.0)
        return self.get_sensor_observations()

    def close(self) -> None:
        self.closed = True


def module() -> types.ModuleType:
    """The stand-in as a module object (``habitat=`` of `HabitatSimulator`, or ``sys.modules["habitat_sim"]``)."""
    m = types.ModuleType("habitat_sim")
    for name in ("SensorType", "SimulatorConfiguration", "CameraSensorSpec", "Configuration", "Simulator",
                 "AgentState", "ShortestPath", "MultiGoalShortestPath"):
        setattr(m, name, globals()[name])
    m.agent = types.SimpleNamespace(AgentConfiguration=AgentConfiguration, ActionSpec=ActionSpec,
                                    ActuationSpec=ActuationSpec)
    m.utils = types.SimpleNamespace(common=types.SimpleNamespace(quat_from_coeffs=quat_from_coeffs,
                                                                 quat_to_coeffs=quat_to_coeffs))
    return m
