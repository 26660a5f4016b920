"""Semantic annotations of real scenes: which object, of which category, every face of a scene belongs to.

Two published layouts, found beside the scene file the way habitat-sim finds them:

- **HM3D**: ``X.semantic.glb`` (the scene's geometry, its textures painted one flat colour per object)
  and ``X.semantic.txt`` (a header line ``HM3D Semantic Annotations``, then one CSV row per object:
  ``id,RRGGBB,"category",region``). A face's object is the row whose colour it shows: the semantic
  texture sampled with nearest filtering at the face's UV centroid (the centroid lies inside the face,
  so a face that touches a colour border still reads its own colour), or the face's vertex/base colour
  where the mesh has no texture. Faces of a colour no row names are unannotated (-1).
- **MP3D**: ``X_semantic.ply`` (faces carry an ``object_id`` property) and ``X.house`` (``ASCII 1.1``;
  ``C`` rows name categories, ``#`` standing for a space; ``O`` rows give each object its region and
  category). The default category is the mpcat40 name, as habitat's ``mapping="mpcat40"``.

A habitat stage config can name the files itself (``semantic_asset``, ``semantic_descriptor_filename``);
the semantic mesh then shares the stage's up/front axes and scale. `load_scene_semantics(path)` returns
None when a scene has no annotation files, and raises NavmemError naming the file and line when one is
malformed or half of a pair is missing. The semantic mesh is drawn by the renderer for the semantic
sensor (a second pass), as habitat draws its semantic mesh; its objects become the simulator's scene graph.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navmem.errors import NavmemError
from navmem.scene.house import Box, SceneObject
from navmem.scene.mesh import MeshScene, load_mesh_asset, stage_axes

HM3D_HEADER = "HM3D Semantic Annotations"
MP3D_HEADER = "ASCII 1.1"


@dataclass(frozen=True)
class SemanticObject:
    """One annotated object: its id in the semantic mesh, its category, its region (room) index."""

    object_id: int
    category: str
    region: int
    color: tuple[int, int, int] | None = None  # HM3D's colour code in the semantic texture


@dataclass
class SceneSemantics:
    """A scene's annotated objects and the semantic mesh whose `instance` is each face's object id."""

    source: str  # "hm3d" or "mp3d"
    objects: dict[int, SemanticObject]
    mesh: MeshScene

    def categories(self) -> dict[int, str]:
        """Object id -> category, for every annotated object that has faces."""
        present = set(np.unique(self.mesh.instance).tolist())
        return {i: o.category for i, o in self.objects.items() if i in present}

    def scene_objects(self) -> tuple[SceneObject, ...]:
        """Every annotated object with faces as a scene-graph record: its faces' axis-aligned box.

        Its room is -1: the scene graph of a mesh scene has no room rectangles (HM3D's regions carry no
        geometry), so an object's region stays in `SemanticObject.region`."""
        records = []
        order = np.argsort(self.mesh.instance, kind="stable")
        ids, starts = np.unique(self.mesh.instance[order], return_index=True)
        for object_id, faces in zip(ids.tolist(), np.split(order, starts[1:]), strict=True):
            if object_id not in self.objects:
                continue
            points = self.mesh.triangles[faces].reshape(-1, 3)
            lo, hi = points.min(axis=0).astype(float), points.max(axis=0).astype(float)
            centre, half = (lo + hi) / 2.0, (hi - lo) / 2.0
            obj = self.objects[object_id]
            color = tuple(c / 255.0 for c in obj.color) if obj.color else (0.5, 0.5, 0.5)
            records.append(SceneObject(
                instance_id=object_id, category=obj.category, color_name="", material_name="", room_id=-1,
                position=(float(centre[0]), float(lo[1]), float(centre[2])), yaw=0.0,
                size=tuple(float(v) for v in 2.0 * half),  # type: ignore[arg-type]
                parts=(Box(tuple(float(v) for v in centre), tuple(float(v) for v in half), 0.0, color),)))  # type: ignore[arg-type]
        return tuple(records)


# ----------------------------------------------------------------------------- descriptor files
def read_hm3d_semantic_txt(path: str | Path) -> dict[int, SemanticObject]:
    """The objects of an HM3D ``.semantic.txt`` (module doc); NavmemError naming the line when malformed."""
    path = Path(path)
    lines = _read_lines(path)
    if not lines or lines[0].strip() != HM3D_HEADER:
        raise NavmemError(f"{path}: not an HM3D semantic file (its first line must be {HM3D_HEADER!r})")
    objects: dict[int, SemanticObject] = {}
    for number, row in enumerate(csv.reader(lines[1:]), start=2):
        if not row:
            continue
        if len(row) != 4:
            raise NavmemError(f"{path}:{number}: expected id,RRGGBB,\"category\",region, got {len(row)} fields")
        try:
            object_id, hex_color, region = int(row[0]), row[1].strip().removeprefix("0x"), int(row[3])
            if len(hex_color) != 6:
                raise ValueError(f"colour {row[1]!r} is not six hex digits")
            color = (int(hex_color[0:2], 16), int(hex_color[2:4], 16), int(hex_color[4:6], 16))
        except ValueError as exc:
            raise NavmemError(f"{path}:{number}: {exc}") from None
        if object_id in objects:
            raise NavmemError(f"{path}:{number}: object id {object_id} appears twice")
        objects[object_id] = SemanticObject(object_id, row[2].strip(), region, color)
    return objects


def read_mp3d_house(path: str | Path, mapping: str = "mpcat40") -> dict[int, SemanticObject]:
    """The objects of an MP3D ``.house`` file with their categories (`mapping` "mpcat40" or "raw")."""
    if mapping not in ("mpcat40", "raw"):
        raise NavmemError(f"category mapping must be 'mpcat40' or 'raw', got {mapping!r}")
    path = Path(path)
    lines = _read_lines(path)
    if not lines or lines[0].strip() != MP3D_HEADER:
        raise NavmemError(f"{path}: not an MP3D house file (its first line must be {MP3D_HEADER!r})")
    categories: dict[int, str] = {}
    rows: list[tuple[int, int, int, int]] = []  # (line number, object, region, category)
    for number, line in enumerate(lines[1:], start=2):
        tokens = line.split()
        if not tokens or tokens[0] not in ("C", "O"):
            continue
        try:
            if tokens[0] == "C":  # C index mapping_index mapping_name mpcat40_index mpcat40_name ...
                raw, mpcat40 = tokens[3].replace("#", " "), tokens[5].replace("#", " ")
                categories[int(tokens[1])] = mpcat40 if mapping == "mpcat40" else raw
            else:  # O index region category px py pz ...
                rows.append((number, int(tokens[1]), int(tokens[2]), int(tokens[3])))
        except (IndexError, ValueError):
            raise NavmemError(f"{path}:{number}: a malformed {tokens[0]} row: {line.strip()[:80]!r}") from None
    objects: dict[int, SemanticObject] = {}
    for number, object_id, region, category in rows:
        if category >= 0 and category not in categories:
            raise NavmemError(f"{path}:{number}: object {object_id} names category {category}, which no C row defines")
        objects[object_id] = SemanticObject(object_id, categories.get(category, "unknown"), region)
    return objects


def _read_lines(path: Path) -> list[str]:
    if not path.is_file():
        raise NavmemError(f"{path}: no such semantic annotation file")
    try:
        return path.read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise NavmemError(f"{path}: not a readable text file ({type(exc).__name__})") from None


# ----------------------------------------------------------------------------- face labels
def face_colors(mesh: MeshScene) -> np.ndarray:
    """(N, 3) uint8 colour each face shows: its texture at the UV centroid (nearest texel), else its colour."""
    colors = np.clip(np.rint(mesh.colors * 255.0), 0, 255).astype(np.uint8)
    for material in np.unique(mesh.material[mesh.material >= 0]).tolist():
        select = mesh.material == material
        texture = mesh.textures[material]
        h, w = texture.shape[:2]
        uv = mesh.uvs[select].mean(axis=1) % 1.0  # textures repeat, as the renderer draws them
        col = np.minimum((uv[:, 0] * w).astype(int), w - 1)
        row = np.minimum(((1.0 - uv[:, 1]) * h).astype(int), h - 1)  # glTF's v runs top-down from 1
        colors[select] = texture[row, col]
    return colors


def hm3d_face_ids(mesh: MeshScene, objects: dict[int, SemanticObject]) -> np.ndarray:
    """(N,) object id of each face by its colour (module doc); -1 where no object has the colour."""
    packed = {(c[0] << 16) | (c[1] << 8) | c[2]: i for i, o in objects.items() if (c := o.color) is not None}
    faces = face_colors(mesh).astype(np.int64)
    keys = (faces[:, 0] << 16) | (faces[:, 1] << 8) | faces[:, 2]
    table_keys = np.array(sorted(packed), dtype=np.int64)
    table_ids = np.array([packed[k] for k in table_keys.tolist()], dtype=np.int32)
    if len(table_keys) == 0:
        return np.full(len(keys), -1, np.int32)
    at = np.clip(np.searchsorted(table_keys, keys), 0, len(table_keys) - 1)
    return np.where(table_keys[at] == keys, table_ids[at], -1).astype(np.int32)


def ply_object_ids(path: Path, faces: int) -> np.ndarray:
    """(faces,) the ``object_id`` face property of an MP3D semantic ``.ply``, in file order."""
    import trimesh

    try:
        raw = trimesh.load(str(path), process=False).metadata["_ply_raw"]["face"]["data"]
        ids = np.asarray(raw["object_id"]).reshape(-1)
    except (KeyError, TypeError, ValueError, AttributeError):
        raise NavmemError(f"{path}: an MP3D semantic mesh needs an object_id property on its faces") from None
    if len(ids) != faces:
        raise NavmemError(f"{path}: {len(ids)} face object ids for {faces} faces")
    return ids.astype(np.int32)


# ----------------------------------------------------------------------------- finding and loading
def semantic_files(path: str | Path) -> tuple[str, Path, Path] | None:
    """(source, semantic mesh, descriptor) for the scene at `path`, None when it has no annotations."""
    path = Path(path)
    if path.name.endswith(".json"):
        try:
            cfg = json.loads(path.read_text())
        except (OSError, ValueError):
            cfg = {}
        mesh, descriptor = cfg.get("semantic_asset"), cfg.get("semantic_descriptor_filename")
        if mesh or descriptor:
            if not (mesh and descriptor):
                raise NavmemError(f"{path}: a stage with semantics names both semantic_asset and "
                                  f"semantic_descriptor_filename")
            descriptor_path = path.parent / descriptor
            source = "mp3d" if descriptor_path.suffix == ".house" else "hm3d"
            return source, path.parent / mesh, descriptor_path
        path = path.parent / str(cfg.get("render_asset", path.name))
    stem = path.name.removesuffix(path.suffix).removesuffix(".basis")
    candidates = (("hm3d", f"{stem}.semantic.glb", f"{stem}.semantic.txt"), ("mp3d", f"{stem}_semantic.ply", f"{stem}.house"))
    for source, mesh, descriptor in candidates:
        mesh_path, descriptor_path = path.parent / mesh, path.parent / descriptor
        if mesh_path.is_file() or descriptor_path.is_file():
            missing = descriptor_path if mesh_path.is_file() else mesh_path
            if not missing.is_file():
                raise NavmemError(f"{path}: its {source.upper()} semantics need {missing.name} beside it")
            return source, mesh_path, descriptor_path
    return None


def load_scene_semantics(path: str | Path) -> SceneSemantics | None:
    """The semantics of the scene at `path` (module doc), None when it has none."""
    found = semantic_files(path)
    if found is None:
        return None
    source, mesh_path, descriptor = found
    up, front, scale = stage_axes(Path(path))
    if source == "hm3d":
        objects = read_hm3d_semantic_txt(descriptor)
        mesh = load_mesh_asset(mesh_path, up, front, scale, scene_id=mesh_path.name)
        ids = hm3d_face_ids(mesh, objects)
    else:
        objects = read_mp3d_house(descriptor)
        mesh = load_mesh_asset(mesh_path, up, front, scale, scene_id=mesh_path.name, process=False)
        ids = ply_object_ids(mesh_path, len(mesh.triangles))
        ids = np.where(np.isin(ids, list(objects)), ids, -1).astype(np.int32)
    mesh.instance = ids
    mesh.instance_names = [objects[i].category if i in objects else "" for i in range(int(ids.max(initial=-1)) + 1)]
    return SceneSemantics(source, objects, mesh)
