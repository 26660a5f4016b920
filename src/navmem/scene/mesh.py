"""Real scenes from glTF/GLB files (habitat stages and scenes) without habitat-sim: triangles, colours, walkability.

`load_mesh_scene(path)` reads a ``.glb``/``.gltf`` (with trimesh), or a habitat ``*.stage_config.json``
that names one as its ``render_asset``, and returns a `MeshScene`: every triangle in habitat's world
frame (metres, y up, front -z) with its normal, its UVs and material (base colour factor and texture),
and an instance id per scene-graph node. The stage config's ``up`` and ``front`` give the file's own
axes (a file without a config is taken as Z-up, front +Y, as habitat does: habitat position =
(x, z, -y)); its ``scale`` multiplies positions first.

Where an agent can walk in such a scene is the simulator's business (`navmem.sim.mesh_floors`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navmem.errors import NavmemError

HABITAT_UP = np.array([0.0, 1.0, 0.0])
HABITAT_FRONT = np.array([0.0, 0.0, -1.0])
DEFAULT_UP, DEFAULT_FRONT = (0.0, 0.0, 1.0), (0.0, 1.0, 0.0)  # a bare file: Z-up, front +Y (habitat's default)
MAX_TRIANGLES = 20_000_000


@dataclass
class MeshScene:
    """Triangles in habitat's frame, ready to draw and to walk on (module doc)."""

    scene_id: str
    triangles: np.ndarray  # (N, 3, 3) float32 world positions
    normals: np.ndarray  # (N, 3) float32 unit face normals
    uvs: np.ndarray  # (N, 3, 2) float32 texture coordinates (0 where the mesh has none)
    colors: np.ndarray  # (N, 3) float32 base colour factor in [0, 1]
    material: np.ndarray  # (N,) int32 index into `textures` (-1: no texture)
    instance: np.ndarray  # (N,) int32 instance id (the scene-graph node)
    textures: list[np.ndarray]  # (H, W, 3) uint8 base-colour textures
    instance_names: list[str]

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners of every triangle."""
        pts = self.triangles.reshape(-1, 3)
        return pts.min(axis=0), pts.max(axis=0)


def axes_rotation(up: tuple[float, ...], front: tuple[float, ...]) -> np.ndarray:
    """The rotation taking the file's `up` to +y and its `front` to -z (habitat's frame)."""
    u, f = np.asarray(up, float), np.asarray(front, float)
    if np.linalg.norm(u) == 0 or np.linalg.norm(f) == 0 or abs(np.dot(u, f)) > 1e-6 * np.linalg.norm(u) * np.linalg.norm(f):
        raise NavmemError(f"stage axes up {list(up)} and front {list(front)} must be non-zero and perpendicular")
    u, f = u / np.linalg.norm(u), f / np.linalg.norm(f)
    source = np.stack([u, f, np.cross(u, f)], axis=1)
    target = np.stack([HABITAT_UP, HABITAT_FRONT, np.cross(HABITAT_UP, HABITAT_FRONT)], axis=1)
    return target @ source.T


def _stage(path: Path) -> tuple[Path, tuple, tuple, np.ndarray]:
    """(asset, up, front, scale) of a stage config, or of a bare asset with habitat's defaults."""
    if not path.name.endswith(".json"):
        return path, DEFAULT_UP, DEFAULT_FRONT, np.ones(3)
    try:
        cfg = json.loads(path.read_text())
        asset = path.parent / cfg["render_asset"]
        up, front = tuple(cfg.get("up", DEFAULT_UP)), tuple(cfg.get("front", DEFAULT_FRONT))
        scale = np.asarray(cfg.get("scale", [1.0, 1.0, 1.0]), float) * float(cfg.get("units_to_meters", 1.0))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise NavmemError(f"{path}: not a habitat stage config ({type(exc).__name__}: {exc})") from None
    if scale.shape != (3,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
        raise NavmemError(f"{path}: scale must be three positive numbers")
    return asset, up, front, scale


def stage_axes(path: Path) -> tuple[tuple, tuple, np.ndarray]:
    """(up, front, scale) the scene file at `path` is read with (its stage config's, or habitat's defaults)."""
    return _stage(Path(path))[1:]


def _texture(material: object) -> np.ndarray | None:
    image = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
    if image is None:
        return None
    return np.asarray(image.convert("RGB"), dtype=np.uint8)


def _base_color(material: object) -> np.ndarray:
    factor = getattr(material, "baseColorFactor", None)
    if factor is None:
        factor = getattr(material, "main_color", None)
    c = np.asarray(factor if factor is not None else (255, 255, 255, 255), dtype=np.float32)[:3]
    return c / 255.0 if c.max() > 1.0 else c


def _face_colors(visual: object, material: object, faces: np.ndarray) -> np.ndarray:
    """(F, 3) base colour per face: the mesh's vertex or face colours where it has them, else its material's."""
    kind = getattr(visual, "kind", None)
    if kind == "vertex":
        return np.asarray(visual.vertex_colors, np.float32)[faces][:, :, :3].mean(axis=1) / 255.0
    if kind == "face":
        return np.asarray(visual.face_colors, np.float32)[:, :3] / 255.0
    return np.repeat(_base_color(material)[None], len(faces), axis=0)


def load_mesh_scene(path: str | Path) -> MeshScene:
    """Read a glTF/GLB scene or stage config into habitat's frame (module doc); NavmemError on bad files."""
    path = Path(path)
    if not path.is_file():
        raise NavmemError(f"{path}: no such scene file")
    asset, up, front, scale = _stage(path)
    if not asset.is_file():
        raise NavmemError(f"{path}: its render asset {asset} does not exist")
    return load_mesh_asset(asset, up, front, scale, scene_id=path.name.removesuffix(".json").removesuffix(".stage_config"))


def load_mesh_asset(asset: Path, up: tuple, front: tuple, scale: np.ndarray, scene_id: str,
                    process: bool = True) -> MeshScene:
    """One mesh file (glTF/GLB/PLY) in habitat's frame, read with the given axes and scale.

    `process=False` keeps every face in file order (the per-face properties of a PLY then line up)."""
    try:
        import trimesh
    except ImportError:
        raise NavmemError("reading GLB/glTF scenes needs trimesh (pip install trimesh)") from None
    if not Path(asset).is_file():
        raise NavmemError(f"{asset}: no such mesh file")
    try:
        scene = trimesh.load(str(asset), force="scene", process=process)
    except Exception as exc:  # trimesh raises many types on bad files
        raise NavmemError(f"{asset}: not a readable glTF/GLB scene ({type(exc).__name__}: {exc})") from None
    rotation = axes_rotation(up, front).astype(np.float64)
    parts: dict[str, list] = {k: [] for k in ("tri", "uv", "color", "material", "instance")}
    textures: list[np.ndarray] = []
    names: list[str] = []
    for node in scene.graph.nodes_geometry:
        transform, geometry_name = scene.graph[node]
        mesh = scene.geometry[geometry_name]
        if not hasattr(mesh, "faces") or len(mesh.faces) == 0:
            continue
        vertices = trimesh.transformations.transform_points(mesh.vertices, transform) * scale
        world = vertices @ rotation.T
        faces = np.asarray(mesh.faces)
        visual = mesh.visual
        uv = getattr(visual, "uv", None)
        material = getattr(visual, "material", None)
        texture = _texture(material) if material is not None else None
        if texture is not None:
            textures.append(texture)
        names.append(str(node))
        parts["tri"].append(world[faces])
        parts["uv"].append(np.asarray(uv)[faces] if uv is not None and len(uv) == len(mesh.vertices)
                           else np.zeros((len(faces), 3, 2)))
        parts["color"].append(_face_colors(visual, material, faces))
        parts["material"].append(np.full(len(faces), len(textures) - 1 if texture is not None else -1))
        parts["instance"].append(np.full(len(faces), len(names) - 1))
    if not parts["tri"]:
        raise NavmemError(f"{asset}: the scene holds no triangles")
    triangles = np.concatenate(parts["tri"]).astype(np.float32)
    if len(triangles) > MAX_TRIANGLES:
        raise NavmemError(f"{asset}: {len(triangles)} triangles exceed the {MAX_TRIANGLES} this reader takes")
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 0, normals / np.maximum(length, 1e-12), 0.0).astype(np.float32)
    return MeshScene(scene_id=scene_id, triangles=triangles,
                     normals=normals, uvs=np.concatenate(parts["uv"]).astype(np.float32),
                     colors=np.concatenate(parts["color"]).astype(np.float32),
                     material=np.concatenate(parts["material"]).astype(np.int32),
                     instance=np.concatenate(parts["instance"]).astype(np.int32), textures=textures,
                     instance_names=names)


# ----------------------------------------------------------------------------- walkability
def floor_area(scene: MeshScene, level: float | None = None, tolerance: float = 0.2,
               max_slope_deg: float = 45.0) -> float:
    """Plan area (m²) of the upward-facing triangles (within `tolerance` of `level` if given): the floor polygons'."""
    tri = scene.triangles.astype(np.float64)
    up = scene.normals[:, 1] >= math.cos(math.radians(max_slope_deg))
    near = np.ones(len(tri), bool) if level is None else np.all(np.abs(tri[:, :, 1] - level) <= tolerance, axis=1)
    t = tri[up & near]
    a = t[:, 1] - t[:, 0]
    b = t[:, 2] - t[:, 0]
    return float(np.abs(a[:, 0] * b[:, 2] - a[:, 2] * b[:, 0]).sum() / 2.0)
