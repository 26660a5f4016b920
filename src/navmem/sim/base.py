"""Simulator protocol and the plain data that crosses it.

Conventions (Habitat's): metres, y up, the agent's position is its base on the floor; it looks
along -z at heading 0. `heading` is the yaw about +y in radians; TURN_LEFT increases it, so the
forward vector is (-sin h, 0, -cos h). Episodes store the heading as a quaternion [x, y, z, w]
= [0, sin(h/2), 0, cos(h/2)]; `heading_to_quaternion` / `quaternion_to_heading` convert.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING, Protocol

import numpy as np

from navmem.errors import NavmemError

if TYPE_CHECKING:
    from navmem.episode import Episode
    from navmem.scene.house import Door, Room, SceneObject

Vec3 = tuple[float, float, float]
Rect = tuple[float, float, float, float]  # (x0, z0, x1, z1) on the floor plane, bounds included


class Action(IntEnum):
    """Discrete actions, numbered as in Habitat's VLN-CE task."""

    STOP = 0
    MOVE_FORWARD = 1
    TURN_LEFT = 2
    TURN_RIGHT = 3

    @staticmethod
    def parse(value: object) -> Action:
        """An Action from an int, a name ("move_forward") or an Action; NavmemError otherwise."""
        if isinstance(value, Action):
            return value
        if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            try:
                return Action(int(value))
            except ValueError:
                pass
        if isinstance(value, str) and value.upper() in Action.__members__:
            return Action[value.upper()]
        names = ", ".join(a.name for a in Action)
        raise NavmemError(f"unknown action {value!r}; expected one of {names} or 0-{len(Action) - 1}")


@dataclass(frozen=True)
class SimConfig:
    """Sensor and actuation settings of a simulator."""

    width: int = 128
    height: int = 128
    hfov_deg: float = 90.0
    camera_height: float = 1.25
    forward_step: float = 0.25
    turn_deg: float = 15.0
    agent_radius: float = 0.18
    grid_cell: float = 0.05
    renderer: str = "auto"  # "auto" (moderngl, numpy if EGL fails), "gl" or "numpy"
    max_depth: float = 10.0  # depth beyond this (or no hit) reads as max_depth


@dataclass(frozen=True)
class AgentState:
    """Where the agent is: base position on the floor and heading (radians, see module doc)."""

    position: Vec3
    heading: float

    @property
    def rotation(self) -> tuple[float, float, float, float]:
        """The heading as a quaternion [x, y, z, w]."""
        return heading_to_quaternion(self.heading)


@dataclass
class Observation:
    """One sensor reading. `instruction` and `subgoal` are filled by the task layer, not the simulator."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32, metres along the optical axis
    semantic: np.ndarray  # (H, W) int32 instance ids, -1 where nothing was hit
    state: AgentState
    collided: bool = False
    instruction: str = ""
    subgoal: int = 0
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Island:
    """One connected navigable region: its area, a point on it, and the radius of its bounding circle."""

    index: int
    area_m2: float
    radius_m: float
    point: Vec3


@dataclass(frozen=True)
class SceneGraph:
    """What the loaded scene contains: its objects, rooms and doorways, and the backend's notes.

    Objects, rooms and doors are the plain records of `navmem.scene.house` (an object's footprint
    centre `position` lies on its floor, `size` and `yaw` give its oriented bounding box, `parts`
    its geometry as oriented boxes, at least one); a backend that knows no rooms gives none.
    `info` carries what identifies the scene's build (the embedded backend: `generator_version`).
    """

    scene_id: str
    objects: tuple[SceneObject, ...]
    rooms: tuple[Room, ...] = ()
    doors: tuple[Door, ...] = ()
    info: dict = field(default_factory=dict)

    def object(self, instance_id: int) -> SceneObject:
        """The object with this instance id; NavmemError naming the scene if there is none."""
        for obj in self.objects:
            if obj.instance_id == instance_id:
                return obj
        raise NavmemError(f"scene {self.scene_id}: no object with instance id {instance_id}")

    def has_object(self, instance_id: int) -> bool:
        """Whether an object with this instance id exists."""
        return any(o.instance_id == instance_id for o in self.objects)

    def room(self, room_id: int) -> Room | None:
        """The room with this id, None if there is none (room_id -1: shared elements)."""
        return next((r for r in self.rooms if r.room_id == room_id), None)

    def room_at(self, x: float, z: float) -> Room | None:
        """The room containing floor point (x, z), or None outside every room."""
        return next((r for r in self.rooms if r.contains(x, z)), None)

    def categories(self) -> dict[int, str]:
        """Instance id -> category (what a perfect object detector reports)."""
        return {o.instance_id: o.category for o in self.objects}


class Navigable(Protocol):
    """The walkable space of the loaded scene: what samplers, planners, metrics and preflight use.

    Points are world positions (metres, y up) of the agent's base on the floor. Nothing here assumes
    one floor at height 0: a backend reports the floors it has and the floor each point stands on.
    Islands are numbered by `islands()`, largest first: island 0 is the main one.
    """

    def geodesic_distance(self, a: Vec3, b: Vec3 | Sequence[Vec3]) -> float:
        """Shortest walkable distance from a to b (or the nearest of several b); inf if unreachable.

        End points that are not navigable (an object's centre) are snapped within 1.5 m first.
        """
        ...

    def geodesic_distances(self, points: Sequence[Vec3] | np.ndarray, b: Vec3 | Sequence[Vec3]) -> np.ndarray:
        """Distances (N,) from each of `points` (navigable ones; inf for others) to b or the nearest of several."""
        ...

    def snap(self, p: Vec3, max_distance: float) -> Vec3 | None:
        """The nearest navigable point within `max_distance` metres of p (on p's floor), else None."""
        ...

    def is_navigable(self, p: Vec3) -> bool:
        """Whether the agent can stand at p."""
        ...

    def sample_navigable(self, rng: np.random.Generator, island: int | None = None,
                         within: Rect | None = None) -> Vec3:
        """A navigable point, uniform over the navigable area (of one island, inside a floor rectangle).

        NavmemError when there is none (check with `navigable_points` first).
        """
        ...

    def navigable_points(self, within: Rect | None = None, island: int | None = None) -> np.ndarray:
        """(N, 3) navigable points on the backend's lattice (its resolution), in a fixed order."""
        ...

    def shortest_path(self, a: Vec3, b: Vec3) -> list[Vec3]:
        """Waypoints of a shortest walkable path from a to b ([] when unreachable)."""
        ...

    def islands(self) -> list[Island]:
        """The connected navigable regions, largest first (island 0 is the largest)."""
        ...

    def island_of(self, p: Vec3) -> int | None:
        """Index (into `islands()`) of the region p stands on, None when p is not navigable."""
        ...

    def floor_heights(self) -> list[float]:
        """The height (y) of each floor, lowest first."""
        ...

    def floor_of(self, p: Vec3) -> int:
        """Index (into `floor_heights()`) of the floor nearest below p."""
        ...

    def bounds(self) -> tuple[Vec3, Vec3]:
        """Axis-aligned (lower, upper) corners of the navigable space."""
        ...


class SceneSemantics(Protocol):
    """What the loaded scene means: its objects and rooms, and a picture of it from above."""

    def scene_graph(self) -> SceneGraph:
        """The loaded scene's objects, rooms and doorways (NavmemError before any scene is loaded)."""
        ...

    def render_topdown(self, paths: Sequence = (), markers: Sequence = (), px_per_m: float = 40.0,
                       show_navigable: bool = False, labels: bool = False) -> np.ndarray | None:
        """An (H, W, 3) uint8 map of the loaded scene with paths and markers drawn, None if it has no picture.

        paths: (points, rgb, width_px); markers: (point, rgb, radius_px, shape) as `scene.topdown`.
        show_navigable tints the navigable space; labels names the rooms.
        """
        ...


class Simulator(Navigable, SceneSemantics, Protocol):
    """What agents, samplers and the evaluation harness need from a simulator."""

    config: SimConfig

    def load_scene(self, scene_id: str) -> None:
        """Make `scene_id` the loaded scene (a no-op when it already is)."""
        ...

    def reset(self, episode: Episode) -> Observation:
        """Load the episode's scene if needed and place the agent at its start."""
        ...

    def step(self, action: Action) -> Observation:
        """Apply one action and observe."""
        ...

    def set_state(self, state: AgentState) -> Observation:
        """Teleport the agent (samplers use this) and observe; NavmemError for a position off the map."""
        ...

    def state(self) -> AgentState:
        """The current agent state."""
        ...

    def preview_forward(self, position: Vec3, headings: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where one MOVE_FORWARD from `position` at each heading would end ((N, 3)) and whether it collides ((N,)).

        The simulator's own motion model, without moving the agent or rendering: planners such as
        the shortest-path follower look ahead with it.
        """
        ...

    def close(self) -> None:
        """Release renderer resources."""
        ...


# Builds a simulator with no scene loaded; generation and evaluation workers each call it once.
# It must pickle (a module-level function or a functools.partial of one) to reach spawned workers.
SimulatorFactory = Callable[[], Simulator]


def wrap_heading(heading: float) -> float:
    """The same heading in [-pi, pi]."""
    return math.remainder(heading, 2.0 * math.pi)


def heading_to_quaternion(heading: float) -> tuple[float, float, float, float]:
    """Yaw about +y as a unit quaternion [x, y, z, w]."""
    return (0.0, math.sin(heading / 2.0), 0.0, math.cos(heading / 2.0))


def quaternion_to_heading(q: Sequence[float]) -> float:
    """Yaw about +y of a quaternion [x, y, z, w]; NavmemError if it is not a rotation about y."""
    if len(q) != 4:
        raise NavmemError(f"rotation {list(q)!r} is not a quaternion [x, y, z, w]")
    x, y, z, w = (float(v) for v in q)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if norm < 1e-9 or abs(x) / norm > 1e-4 or abs(z) / norm > 1e-4:
        raise NavmemError(f"rotation {list(q)!r} is not a unit rotation about the y axis")
    return 2.0 * math.atan2(y / norm, w / norm)


def forward_vector(heading: float) -> np.ndarray:
    """Unit vector the agent faces at this heading (in the xz plane)."""
    return np.array([-math.sin(heading), 0.0, -math.cos(heading)])
