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
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError

Vec3 = tuple[float, float, float]

MOVE_TO_RADIUS = 3.0  # success radius of move-to goals (seed 001, A.1; VLN-CE)


@dataclass(frozen=True)
class Goal:
    """One (sub-)goal: where it is, how close counts as success, and what the agent is told."""

    position: Vec3
    radius: float = MOVE_TO_RADIUS
    instruction: str = ""
    object_id: int | None = None
    category: str | None = None
    geodesic_distance: float | None = None  # from this segment's start, when known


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
        """Plain JSON-ready dict."""
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any], source: str = "<episode>") -> Episode:
        """Build from a dict; NavmemError naming `source` and the field on malformed input."""
        try:
            goals = tuple(
                Goal(
                    position=_vec3(g["position"], "goals[].position"),
                    radius=float(g.get("radius", MOVE_TO_RADIUS)),
                    instruction=str(g.get("instruction", "")),
                    object_id=None if g.get("object_id") is None else int(g["object_id"]),
                    category=g.get("category"),
                    geodesic_distance=None if g.get("geodesic_distance") is None else float(g["geodesic_distance"]),
                )
                for g in d["goals"]
            )
            if not goals:
                raise ValueError("episode has no goals")
            rotation = tuple(float(v) for v in d["start_rotation"])
            if len(rotation) != 4:
                raise ValueError(f"start_rotation must have 4 numbers, got {len(rotation)}")
            return Episode(
                episode_id=str(d["episode_id"]),
                scene_id=str(d["scene_id"]),
                start_position=_vec3(d["start_position"], "start_position"),
                start_rotation=rotation,
                goals=goals,
                instruction=str(d.get("instruction", "")),
                reference_path=tuple(_vec3(p, "reference_path[]") for p in d.get("reference_path", ())),
                geodesic_distance=float(d.get("geodesic_distance", 0.0)),
                info=dict(d.get("info", {})),
            )
        except KeyError as exc:
            raise NavmemError(f"{source}: episode is missing field {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise NavmemError(f"{source}: malformed episode ({exc})") from None


def _vec3(v: Any, name: str) -> Vec3:
    values = tuple(float(x) for x in v)
    if len(values) != 3:
        raise ValueError(f"{name} must have 3 numbers, got {len(values)}")
    return values  # type: ignore[return-value]


def episodes_to_bytes(episodes: list[Episode]) -> bytes:
    """The exact bytes of an episodes file (deterministic: sorted keys, mtime 0)."""
    text = json.dumps({"episodes": [e.to_dict() for e in episodes]}, sort_keys=True)
    return gzip.compress(text.encode("utf-8"), mtime=0)


def save_episodes(path: str | Path, episodes: list[Episode]) -> None:
    """Write episodes to `path` (.json.gz) atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(episodes_to_bytes(episodes))
    tmp.replace(path)


def load_episodes(path: str | Path) -> list[Episode]:
    """Read an episodes file (.json.gz or .json); NavmemError on missing, truncated or malformed files."""
    path = Path(path)
    if not path.is_file():
        raise NavmemError(f"{path}: episodes file not found")
    raw = path.read_bytes()
    try:
        text = gzip.decompress(raw).decode("utf-8") if raw[:2] == b"\x1f\x8b" else raw.decode("utf-8")
    except (EOFError, OSError, zlib.error, UnicodeDecodeError) as exc:
        raise NavmemError(f"{path}: truncated or corrupt episodes file ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise NavmemError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
        raise NavmemError(f"{path}: expected an object with an 'episodes' list")
    episodes = [Episode.from_dict(d, source=f"{path}: episodes[{i}]") for i, d in enumerate(data["episodes"])]
    seen: set[str] = set()
    for e in episodes:
        if e.episode_id in seen:
            raise NavmemError(f"{path}: duplicate episode_id {e.episode_id!r}")
        seen.add(e.episode_id)
    return episodes
