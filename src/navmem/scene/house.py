"""The house record: rooms, doorways and objects built from oriented boxes.

Every visible surface of a house (walls, floor, ceiling, door frames and furniture) is an
oriented box owned by a `SceneObject` with an instance id, so that one geometry list feeds both
renderers, the navigation grid and the semantic observation.

Coordinates follow Habitat: metres, y up, the floor at y = 0. A box's `yaw` rotates it about +y
(counter-clockwise seen from above, the same sense as the agent's heading).

JSON round trips are exact: Python's `json` writes floats with `repr`, which reads back to the
same double, and tuples are restored from lists on load.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from navmem.errors import NavmemError

HOUSE_FORMAT_VERSION = 1

Vec3 = tuple[float, float, float]

# Categories of the building itself; they carry instance ids like furniture but are never goals.
STRUCTURAL_CATEGORIES = ("wall", "floor", "ceiling", "door", "doorframe")


@dataclass(frozen=True)
class Box:
    """An oriented box: centre, half sizes along its own axes, rotation about +y, RGB in [0, 1]."""

    center: Vec3
    half_extents: Vec3
    yaw: float
    color: Vec3


@dataclass(frozen=True)
class SceneObject:
    """One semantic instance: a piece of furniture or a structural element."""

    instance_id: int
    category: str
    color_name: str
    material_name: str
    room_id: int  # -1 for elements shared by rooms (outer walls, the floor of a doorway)
    position: Vec3  # centre of the footprint on the floor
    yaw: float
    size: Vec3  # full extent (x, y, z) in the object's own frame
    parts: tuple[Box, ...]

    @property
    def is_structural(self) -> bool:
        """Walls, floor, ceiling and doors: never a navigation target."""
        return self.category in STRUCTURAL_CATEGORIES


@dataclass(frozen=True)
class Room:
    """An axis-aligned rectangular room, bounds (x0, z0, x1, z1) on the floor."""

    room_id: int
    kind: str
    bounds: tuple[float, float, float, float]

    def contains(self, x: float, z: float) -> bool:
        """True if the floor point (x, z) lies inside the room's rectangle."""
        x0, z0, x1, z1 = self.bounds
        return x0 <= x <= x1 and z0 <= z <= z1


@dataclass(frozen=True)
class Door:
    """A doorway between two rooms: the centre of its opening, width, and the wall axis ("x" or "z")."""

    room_a: int
    room_b: int
    center: Vec3
    width: float
    axis: str  # the opening runs along this axis


@dataclass(frozen=True)
class House:
    """A single-floor house: what the generator returns and the simulator loads."""

    seed: int
    rooms: tuple[Room, ...]
    doors: tuple[Door, ...]
    objects: tuple[SceneObject, ...]
    wall_height: float
    bounds: tuple[float, float, float, float]  # (x0, z0, x1, z1) of the whole footprint
    generator: dict[str, Any] = field(default_factory=dict)  # the config that made it

    @property
    def scene_id(self) -> str:
        """The name episodes use for this house."""
        return scene_id_for_seed(self.seed)

    def object(self, instance_id: int) -> SceneObject:
        """The object with this instance id; NavmemError if there is none."""
        for obj in self.objects:
            if obj.instance_id == instance_id:
                return obj
        raise NavmemError(f"house {self.scene_id}: no object with instance id {instance_id}")

    def room_at(self, x: float, z: float) -> Room | None:
        """The room containing floor point (x, z), or None outside every room."""
        for room in self.rooms:
            if room.contains(x, z):
                return room
        return None

    def to_json(self) -> str:
        """Serialise exactly (see the module docstring)."""
        payload = {"format_version": HOUSE_FORMAT_VERSION, **asdict(self)}
        return json.dumps(payload, sort_keys=True)

    @staticmethod
    def from_json(text: str, source: str = "<string>") -> House:
        """Parse a house written by `to_json`; NavmemError naming `source` if it is not one."""
        try:
            data = json.loads(text, parse_constant=_refuse_constant)
        except json.JSONDecodeError as exc:
            raise NavmemError(f"{source}: not valid house JSON ({exc})") from None
        except ValueError as exc:  # NaN or an infinity: valid to Python's reader, not to JSON or a house
            raise NavmemError(f"{source}: {exc}") from None
        except RecursionError:
            raise NavmemError(f"{source}: not a house (JSON nested too deeply)") from None
        if not isinstance(data, dict) or data.get("format_version") != HOUSE_FORMAT_VERSION:
            raise NavmemError(
                f"{source}: expected a house with format_version {HOUSE_FORMAT_VERSION}, "
                f"got {data.get('format_version') if isinstance(data, dict) else type(data).__name__}"
            )
        try:
            return _house_from_dict(data)
        except (KeyError, TypeError, ValueError) as exc:
            raise NavmemError(f"{source}: malformed house field ({exc!r})") from None

    def save(self, path: str | Path) -> None:
        """Write the JSON atomically (unique temporary name, fsync, rename)."""
        from navmem.files import atomic_write_text

        atomic_write_text(path, self.to_json())

    @staticmethod
    def load(path: str | Path) -> House:
        """Read a house JSON file."""
        path = Path(path)
        if not path.is_file():
            raise NavmemError(f"{path}: house file not found")
        return House.from_json(path.read_text(), source=str(path))


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number a house may hold")


def scene_id_for_seed(seed: int) -> str:
    """Scene ids encode the generator seed, so any worker can rebuild the house from the id."""
    return f"house_{seed:05d}"


def scene_seed(scene_id: str) -> int:
    """The integer that seeds a scene's sampling: a navmem house's seed, else a stable hash of the id's
    last path component (a scene file's name, with a floor plan's cell size).

    Samplers draw from `default_rng([seed, scene_seed(scene_id)])`, so a house's episodes stay what
    they were when houses were named by seed, and any other backend's scenes get a fixed key too. Only
    the file's name is hashed, not its folder, so the same scene sampled from another checkout, mount
    or temporary directory gives the same episodes.
    """
    if not isinstance(scene_id, str) or not scene_id:
        raise NavmemError(f"scene id must be a non-empty string, got {scene_id!r}")
    prefix = "house_"
    rest = scene_id[len(prefix):]
    if scene_id.startswith(prefix) and rest.isdigit() and rest.isascii():
        return int(rest)
    return zlib.crc32(PurePosixPath(scene_id.replace("\\", "/")).name.encode("utf-8"))


def seed_from_scene_id(scene_id: str) -> int:
    """Inverse of `scene_id_for_seed`; NavmemError for ids that are not navmem houses."""
    prefix = "house_"
    if not scene_id.startswith(prefix) or not scene_id[len(prefix):].isdigit():
        raise NavmemError(f"scene id {scene_id!r} is not a navmem house (expected 'house_NNNNN')")
    return int(scene_id[len(prefix):])


def _vec(v: Any) -> tuple[float, ...]:
    return tuple(float(x) for x in v)


def _box_from_dict(d: dict[str, Any]) -> Box:
    return Box(_vec(d["center"]), _vec(d["half_extents"]), float(d["yaw"]), _vec(d["color"]))


def _house_from_dict(data: dict[str, Any]) -> House:
    rooms = tuple(Room(int(r["room_id"]), str(r["kind"]), _vec(r["bounds"])) for r in data["rooms"])
    doors = tuple(
        Door(int(d["room_a"]), int(d["room_b"]), _vec(d["center"]), float(d["width"]), str(d["axis"]))
        for d in data["doors"]
    )
    objects = tuple(
        SceneObject(
            instance_id=int(o["instance_id"]),
            category=str(o["category"]),
            color_name=str(o["color_name"]),
            material_name=str(o["material_name"]),
            room_id=int(o["room_id"]),
            position=_vec(o["position"]),
            yaw=float(o["yaw"]),
            size=_vec(o["size"]),
            parts=tuple(_box_from_dict(b) for b in o["parts"]),
        )
        for o in data["objects"]
    )
    return House(
        seed=int(data["seed"]),
        rooms=rooms,
        doors=doors,
        objects=objects,
        wall_height=float(data["wall_height"]),
        bounds=_vec(data["bounds"]),
        generator=dict(data.get("generator", {})),
    )
