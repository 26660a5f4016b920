"""The Episode record, close to Habitat's, and its `.json.gz` files.

A single-step episode has one goal; a multi-step (chained) episode has several, in order, each
with its own instruction and success radius. `instruction` is the whole chain (the sub-goal
instructions joined by "; "), and `reference_path` is the concatenation of the segments' paths.

Files hold `{"episodes": [...]}` as Habitat's do. They are written deterministically: keys
sorted, gzip header without timestamp, so the same episodes give the same bytes.
"""

from __future__ import annotations

import gzip
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError
from navmem.files import atomic_write_bytes
from navmem.jsonfile import read_json

Vec3 = tuple[float, float, float]

MOVE_TO_RADIUS = 3.0  # success radius of move-to goals (Move-to-Anything, A.1; VLN-CE)
MAX_COORDINATE = 1e5  # metres from the scene origin: any real building, far below float trouble
MAX_DISTANCE = 1e6  # metres of path
MAX_RADIUS = 1e3  # a success radius wider than a kilometre is a typo
MAX_INFO_DEPTH = 16  # nesting of the free-form info object
QUATERNION_TOLERANCE = 1e-2  # |q| may differ from 1 by this much (rounded files)


@dataclass(frozen=True)
class Goal:
    """One (sub-)goal: where it is, how close counts as success, and what the agent is told."""

    position: Vec3
    radius: float = MOVE_TO_RADIUS
    instruction: str = ""
    object_id: int | None = None
    category: str | None = None
    geodesic_distance: float | None = None  # from this segment's start, when known
    # where success is measured when the goal is an object seen from several places (ObjectNav's
    # view points): the distance to the nearest; empty means `position` alone
    view_points: tuple[Vec3, ...] = ()

    @property
    def targets(self) -> tuple[Vec3, ...]:
        """The points the success distance is measured to (the nearest counts)."""
        return self.view_points or (self.position,)


@dataclass(frozen=True)
class Episode:
    """A navigation episode in one scene."""

    episode_id: str
    scene_id: str
    start_position: Vec3
    start_rotation: tuple[float, float, float, float]  # quaternion [x, y, z, w]
    goals: tuple[Goal, ...]
    instruction: str
    reference_path: tuple[Vec3, ...] = ()
    geodesic_distance: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def is_multi_step(self) -> bool:
        """True for chained episodes with more than one sub-goal."""
        return len(self.goals) > 1

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (a goal without view points leaves the field out, as files before it had)."""
        d = asdict(self)
        for g in d["goals"]:
            if not g["view_points"]:
                del g["view_points"]
        return d

    @staticmethod
    def from_dict(d: dict[str, Any], source: str = "<episode>") -> Episode:
        """Build from a dict; NavmemError naming `source` and the field on malformed input.

        Every number is checked where it is read: finite and in a sensible range (positions within
        `MAX_COORDINATE` metres, radius > 0, distances >= 0, a unit quaternion), so a NaN, an
        infinity or a typo like 1e300 is refused here rather than scored.
        """
        try:
            if not isinstance(d, dict):
                raise ValueError(f"expected an object, got {type(d).__name__}")
            goals = tuple(_goal(g, f"goals[{k}]") for k, g in enumerate(_list(d["goals"], "goals")))
            if not goals:
                raise ValueError("episode has no goals")
            info = d.get("info", {})
            if not isinstance(info, dict):
                raise ValueError(f"info must be an object, got {type(info).__name__}")
            _check_depth(info, "info")
            return Episode(
                episode_id=_text(d["episode_id"], "episode_id"),
                scene_id=_text(d["scene_id"], "scene_id"),
                start_position=_vec3(d["start_position"], "start_position"),
                start_rotation=_quaternion(d["start_rotation"], "start_rotation"),
                goals=goals,
                instruction=_text(d.get("instruction", ""), "instruction"),
                reference_path=tuple(
                    _vec3(p, f"reference_path[{k}]")
                    for k, p in enumerate(_list(d.get("reference_path", []), "reference_path"))
                ),
                geodesic_distance=_number(d.get("geodesic_distance", 0.0), "geodesic_distance", 0.0, MAX_DISTANCE),
                info=dict(info),
            )
        except KeyError as exc:
            raise NavmemError(f"{source}: episode is missing field {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise NavmemError(f"{source}: malformed episode ({exc})") from None


def _number(v: Any, name: str, lo: float, hi: float, strict_lo: bool = False) -> float:
    """A finite JSON number in [lo, hi] ((lo, hi] with `strict_lo`); ValueError naming `name` otherwise."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{name} must be a number, got {type(v).__name__}")
    try:
        x = float(v)
    except OverflowError:
        raise ValueError(f"{name} is out of range") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x}")
    if x < lo or x > hi or (strict_lo and x <= lo):
        bound = f"> {lo:g}" if strict_lo else f">= {lo:g}"
        raise ValueError(f"{name} must be {bound} and <= {hi:g}, got {x:g}")
    return x


def _list(v: Any, name: str) -> list[Any]:
    if not isinstance(v, (list, tuple)):
        raise ValueError(f"{name} must be a list, got {type(v).__name__}")
    return list(v)


def _text(v: Any, name: str) -> str:
    if isinstance(v, bool) or not isinstance(v, (str, int)):
        raise ValueError(f"{name} must be text, got {type(v).__name__}")
    return str(v)


def _vec3(v: Any, name: str) -> Vec3:
    values = tuple(_number(x, f"{name}[{i}]", -MAX_COORDINATE, MAX_COORDINATE) for i, x in enumerate(_list(v, name)))
    if len(values) != 3:
        raise ValueError(f"{name} must have 3 numbers, got {len(values)}")
    return values  # type: ignore[return-value]


def _quaternion(v: Any, name: str) -> tuple[float, float, float, float]:
    values = tuple(_number(x, f"{name}[{i}]", -2.0, 2.0) for i, x in enumerate(_list(v, name)))
    if len(values) != 4:
        raise ValueError(f"{name} must have 4 numbers, got {len(values)}")
    norm = math.sqrt(sum(x * x for x in values))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise ValueError(f"{name} must be a unit quaternion [x, y, z, w], its norm is {norm:g}")
    return values  # type: ignore[return-value]


def _goal(g: Any, name: str) -> Goal:
    if not isinstance(g, dict):
        raise ValueError(f"{name} must be an object, got {type(g).__name__}")
    object_id = g.get("object_id")
    integral = isinstance(object_id, int) and not isinstance(object_id, bool)
    if object_id is not None and (not integral or abs(object_id) > 2**31):
        raise ValueError(f"{name}.object_id must be an integer, got {object_id!r}")
    category = g.get("category")
    if category is not None and not isinstance(category, str):
        raise ValueError(f"{name}.category must be text, got {type(category).__name__}")
    geodesic = g.get("geodesic_distance")
    if geodesic is not None:
        geodesic = _number(geodesic, f"{name}.geodesic_distance", 0.0, MAX_DISTANCE)
    return Goal(
        position=_vec3(g["position"], f"{name}.position"),
        radius=_number(g.get("radius", MOVE_TO_RADIUS), f"{name}.radius", 0.0, MAX_RADIUS, strict_lo=True),
        instruction=_text(g.get("instruction", ""), f"{name}.instruction"),
        object_id=object_id,
        category=category,
        geodesic_distance=geodesic,
        view_points=tuple(_vec3(p, f"{name}.view_points[{k}]")
                          for k, p in enumerate(_list(g.get("view_points", []), f"{name}.view_points"))),
    )


def _check_depth(value: Any, name: str) -> None:
    """Refuse containers nested deeper than MAX_INFO_DEPTH (walked without recursion)."""
    stack = [(value, 1)]
    while stack:
        v, depth = stack.pop()
        if isinstance(v, (dict, list)):
            if depth > MAX_INFO_DEPTH:
                raise ValueError(f"{name} is nested deeper than {MAX_INFO_DEPTH} levels")
            stack.extend((c, depth + 1) for c in (v.values() if isinstance(v, dict) else v))
            continue
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{name} holds a non-finite number {v}")


def subtask_info(episode: Episode, index: int) -> dict[str, Any]:
    """What the episode says about sub-goal `index` beyond its Goal (lifelong: kind, revisit, image pose)."""
    subtasks = episode.info.get("subtasks")
    if isinstance(subtasks, list) and index < len(subtasks) and isinstance(subtasks[index], dict):
        return subtasks[index]
    return {}


def episodes_to_bytes(episodes: list[Episode]) -> bytes:
    """The exact bytes of an episodes file (deterministic: sorted keys, mtime 0; strict JSON)."""
    try:
        text = json.dumps({"episodes": [e.to_dict() for e in episodes]}, sort_keys=True, allow_nan=False)
    except ValueError as exc:  # NaN or infinity somewhere: such a file could not be read back
        raise NavmemError(f"episodes hold a non-finite number ({exc}); refusing to write invalid JSON") from None
    return gzip.compress(text.encode("utf-8"), mtime=0)


def save_episodes(path: str | Path, episodes: list[Episode]) -> None:
    """Write episodes to `path` (.json.gz) atomically: a unique temporary name, fsync, rename."""
    atomic_write_bytes(path, episodes_to_bytes(episodes))


def load_episodes(path: str | Path) -> list[Episode]:
    """Read an episodes file (.json.gz or .json); NavmemError on missing, truncated or malformed files."""
    path = Path(path)
    if not path.is_file():
        raise NavmemError(f"{path}: episodes file not found")
    data = read_json(path, "episodes file")
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
        raise NavmemError(f"{path}: expected an object with an 'episodes' list")
    episodes = [Episode.from_dict(d, source=f"{path}: episodes[{i}]") for i, d in enumerate(data["episodes"])]
    seen: set[str] = set()
    for e in episodes:
        if e.episode_id in seen:
            raise NavmemError(f"{path}: duplicate episode_id {e.episode_id!r}")
        seen.add(e.episode_id)
    return episodes
