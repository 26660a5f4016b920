"""Real scenes from glTF/GLB files (habitat stages and scenes) without habitat-sim: triangles, colours, walkability.

`load_mesh_scene(path)` reads a ``.glb``/``.gltf`` (with trimesh), or a habitat ``*.stage_config.json``
that names one as its ``render_asset``, and returns a `MeshScene`: every triangle in habitat's world
frame (metres, y up, front -z) with its normal, its UVs and material (base colour factor and texture),
and an instance id per scene-graph node. The stage config's ``up`` and ``front`` give the file's own
axes (a file without a config is taken as Z-up, front +Y, as habitat does: habitat position =
(x, z, -y)); its ``scale`` multiplies positions first.

`walkable_floors(scene, ...)` builds one navigation grid per floor from a height field: at every cell
centre, the heights of the upward-facing surfaces (slope under ``max_slope``) above it; a surface is
standable where nothing else lies between ``max_climb`` and ``agent_height`` above it; neighbouring
cells more than ``max_climb`` apart in height are a ledge, not a step; standable cells farther than
``agent_radius`` from every unstandable one are navigable. Floors are the standable heights grouped
at least ``agent_height`` apart. A surface inside a closed solid taller than the agent (the first
surface above it faces up, within ``max_solid_height``) is not standable: a wardrobe's footprint.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from navmem.errors import NavmemError
from navmem.sim.navgrid import NavGrid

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
def surface_heights(scene: MeshScene, cell: float, origin: tuple[float, float], shape: tuple[int, int]):
    """Per cell centre, every triangle's height above it: (cell row, cell col, height, upward) arrays."""
    rows_out, cols_out, heights, upward = [], [], [], []
    ox, oz = origin
    for k, tri in enumerate(scene.triangles.astype(np.float64)):
        (x0, _, z0), (x1, _, z1), (x2, _, z2) = tri
        det = (z1 - z2) * (x0 - x2) + (x2 - x1) * (z0 - z2)
        if abs(det) < 1e-12:
            continue  # vertical (or degenerate) in plan: it covers no cell centre
        c0 = max(0, int(math.floor((min(x0, x1, x2) - ox) / cell - 0.5)) + 1)
        c1 = min(shape[1] - 1, int(math.floor((max(x0, x1, x2) - ox) / cell - 0.5)))
        r0 = max(0, int(math.floor((min(z0, z1, z2) - oz) / cell - 0.5)) + 1)
        r1 = min(shape[0] - 1, int(math.floor((max(z0, z1, z2) - oz) / cell - 0.5)))
        if c1 < c0 or r1 < r0:
            continue
        cc, rr = np.meshgrid(np.arange(c0, c1 + 1), np.arange(r0, r1 + 1))
        px, pz = ox + (cc + 0.5) * cell, oz + (rr + 0.5) * cell
        a = ((z1 - z2) * (px - x2) + (x2 - x1) * (pz - z2)) / det
        b = ((z2 - z0) * (px - x2) + (x0 - x2) * (pz - z2)) / det
        c = 1.0 - a - b
        inside = (a >= -1e-9) & (b >= -1e-9) & (c >= -1e-9)
        if not inside.any():
            continue
        h = a * tri[0, 1] + b * tri[1, 1] + c * tri[2, 1]
        rows_out.append(rr[inside])
        cols_out.append(cc[inside])
        heights.append(h[inside])
        upward.append(np.full(int(inside.sum()), float(scene.normals[k, 1])))
    if not rows_out:
        return (np.zeros(0, int),) * 2 + (np.zeros(0),) * 2
    return (np.concatenate(rows_out), np.concatenate(cols_out), np.concatenate(heights), np.concatenate(upward))


def walkable_floors(scene: MeshScene, cell: float = 0.05, agent_radius: float = 0.18, agent_height: float = 1.5,
                    max_climb: float = 0.2, max_slope_deg: float = 45.0,
                    max_solid_height: float = 2.5) -> list[NavGrid]:
    """One `NavGrid` per floor, lowest first (module doc)."""
    lo, hi = scene.bounds
    origin = (float(lo[0]) - cell, float(lo[2]) - cell)
    shape = (int(math.ceil((hi[2] - lo[2]) / cell)) + 2, int(math.ceil((hi[0] - lo[0]) / cell)) + 2)
    if shape[0] * shape[1] > 50_000_000:
        raise NavmemError(f"scene {scene.scene_id}: {shape} cells at {cell} m is too fine a grid")
    rows, cols, heights, upward = surface_heights(scene, cell, origin, shape)
    flat = upward >= math.cos(math.radians(max_slope_deg))
    key = rows * shape[1] + cols
    stand = _has_headroom(key, heights, max_climb, agent_height) & flat
    stand &= ~_inside_solid(key, heights, upward, max_climb, max_solid_height)
    labels, levels = _floor_levels(heights, stand, max_climb, agent_height)
    if not levels:
        return []
    grids = []
    for k, level in enumerate(levels):
        pick = labels == k
        r, c, h = rows[pick], cols[pick], heights[pick]
        height = np.full(shape, -np.inf)
        np.maximum.at(height, (r, c), h)  # the highest standable surface per cell (a rug, not the floor under it)
        standable = np.isfinite(height)
        padded = np.pad(height, 1, constant_values=-np.inf)
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            neighbour = padded[1 + dr:1 + dr + shape[0], 1 + dc:1 + dc + shape[1]]
            with np.errstate(invalid="ignore"):  # -inf - -inf where neither cell has a surface
                standable &= ~(np.isfinite(neighbour) & (np.abs(neighbour - height) > max_climb))  # a ledge
        clearance = ndimage.distance_transform_edt(np.pad(standable, 1))[1:-1, 1:-1] * cell
        navigable = standable & (clearance > agent_radius)
        grids.append(NavGrid(navigable, origin, cell, agent_radius, occupied=~standable, floor_y=float(level)))
    return grids


def _has_headroom(key: np.ndarray, heights: np.ndarray, max_climb: float, agent_height: float) -> np.ndarray:
    """Per surface: no other surface of its cell lies between `max_climb` and `agent_height` above it."""
    base = heights.min() - 1.0
    span = heights.max() - base + agent_height + 1.0
    composite = key.astype(np.float64) * span + (heights - base)  # sorts by cell, then height
    order = np.sort(composite)
    lo = np.searchsorted(order, composite + max_climb, side="right")
    hi = np.searchsorted(order, composite + agent_height, side="left")
    return hi <= lo


def _inside_solid(key: np.ndarray, heights: np.ndarray, upward: np.ndarray, max_climb: float,
                  max_height: float) -> np.ndarray:
    """Per surface: the next surface of its cell above `max_climb` faces up and lies within `max_height`.

    Why: under a closed solid taller than the agent (a wardrobe, a fridge) the headroom test sees only
    the solid's bottom, at floor level, and its top, out of reach; from inside a closed mesh the first
    surface above is its top, seen from below with its outward normal up. A ceiling faces down, and a
    storey above stands higher than `max_height`, so neither counts."""
    base = heights.min() - 1.0
    span = heights.max() - base + max_climb + max_height + 1.0
    composite = key.astype(np.float64) * span + (heights - base)
    order = np.argsort(composite, kind="stable")
    sorted_composite = composite[order]
    nxt = np.searchsorted(sorted_composite, composite + max_climb, side="right")
    found = nxt < len(order)
    above = order[np.minimum(nxt, len(order) - 1)]
    return found & (key[above] == key) & (heights[above] - heights <= max_height) & (upward[above] > 0)


def _floor_levels(heights: np.ndarray, stand: np.ndarray, max_climb: float, agent_height: float,
                  min_count: int = 100) -> tuple[np.ndarray, list[float]]:
    """Which floor each surface belongs to (-1: none) and the floors' heights, lowest first.

    Standable heights are grouped where consecutive ones lie within `max_climb` (a floor, or sloped
    ground, is one dense run of heights). A group is a floor unless a larger group lies less than
    `agent_height` below it (a table top over the room's floor), or it has fewer than `min_count` cells.
    """
    labels = np.full(len(heights), -1)
    idx = np.flatnonzero(stand)
    if idx.size == 0:
        return labels, []
    order = idx[np.argsort(heights[idx], kind="stable")]
    breaks = np.flatnonzero(np.diff(heights[order]) > max_climb) + 1
    groups = np.split(order, breaks)
    medians = [float(np.median(heights[g])) for g in groups]
    levels: list[float] = []
    for g, m in zip(groups, medians):
        below = [len(o) for o, mo in zip(groups, medians) if m - agent_height < mo < m and len(o) > len(g)]
        if len(g) >= min_count and not below:
            labels[g] = len(levels)
            levels.append(m)
    return labels, levels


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
