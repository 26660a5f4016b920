"""Synthetic annotated scenes in HM3D's and MP3D's published layouts (no real annotated scene can be shipped).

One Z-up room (a 6 m x 4 m floor slab, a wall, a tall cabinet and a table), written three ways:
``room.glb`` (the render mesh, one material colour per node), HM3D's ``room.semantic.glb`` (the same
boxes, UV-mapped onto one texel each of a colour-code texture) + ``room.semantic.txt``, and MP3D's
``room_semantic.ply`` (binary, an ``object_id`` per face) + ``room.house``. BOXES gives each box's
mesh-frame centre and extents, so tests can compute the expected labels independently.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# name: (centre (x, y, z) Z-up, extents, render colour, HM3D code colour, object id, category) - the wall has no row
BOXES = {
    "floor": ((0.0, 0.0, -0.05), (6.0, 4.0, 0.1), (180, 170, 150), (10, 20, 30), 1, "floor"),
    "wall": ((3.05, 0.0, 1.0), (0.1, 4.0, 2.0), (220, 220, 210), (99, 99, 99), 0, ""),
    "cabinet": ((1.5, 1.0, 1.0), (0.5, 0.5, 2.0), (120, 60, 30), (200, 16, 64), 7, "cabinet"),
    "table": ((-1.5, -0.8, 0.4), (1.2, 0.8, 0.8), (60, 120, 200), (3, 140, 250), 9, "table, dining"),
}
ANNOTATED = ("floor", "cabinet", "table")


def _box(name: str):  # noqa: ANN202 - a trimesh.Trimesh
    import trimesh

    centre, extents, *_ = BOXES[name]
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(centre))


def habitat_box(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) corners of a box in habitat's frame: position = (x, z, -y) of the Z-up mesh."""
    centre, extents, *_ = BOXES[name]
    c, e = np.asarray(centre), np.asarray(extents) / 2.0
    lo, hi = c - e, c + e
    return np.array([lo[0], lo[2], -hi[1]]), np.array([hi[0], hi[2], -lo[1]])


def write_render_mesh(folder: Path) -> Path:
    """``room.glb``: every box a node with its own flat material colour."""
    import trimesh

    scene = trimesh.Scene()
    for name, (*_, colour, _code, _id, _cat) in BOXES.items():
        mesh = _box(name)
        mesh.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
            baseColorFactor=[*colour, 255]))
        scene.add_geometry(mesh, node_name=name, geom_name=name)
    path = folder / "room.glb"
    path.write_bytes(scene.export(file_type="glb"))
    return path


def write_hm3d(folder: Path) -> Path:
    """HM3D's pair beside ``room.glb``: the colour-coded semantic mesh and the annotation table."""
    import trimesh
    from PIL import Image

    names = list(BOXES)
    texture = Image.fromarray(np.array([[BOXES[n][3] for n in names]], np.uint8))  # 1 x K texels
    scene = trimesh.Scene()
    for k, name in enumerate(names):
        mesh = _box(name)
        uv = np.tile([(k + 0.5) / len(names), 0.5], (len(mesh.vertices), 1))
        mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=texture)
        scene.add_geometry(mesh, node_name=name, geom_name=name)
    (folder / "room.semantic.glb").write_bytes(scene.export(file_type="glb"))
    rows = ["HM3D Semantic Annotations"]
    for name in ANNOTATED:
        _c, _e, _colour, code, object_id, category = BOXES[name]
        rows.append(f'{object_id},{code[0]:02X}{code[1]:02X}{code[2]:02x},"{category}",{object_id % 3}')
    (folder / "room.semantic.txt").write_text("\n".join(rows) + "\n")
    return folder / "room.glb"


def write_mp3d(folder: Path) -> Path:
    """MP3D's pair beside ``room.glb``: a binary semantic PLY with face object ids, and the house file."""
    vertices, faces, ids = [], [], []
    for name, (*_, object_id, _cat) in BOXES.items():
        mesh = _box(name)
        faces.append(np.asarray(mesh.faces) + sum(len(v) for v in vertices))
        vertices.append(np.asarray(mesh.vertices, np.float32))
        ids.append(np.full(len(mesh.faces), object_id if name in ANNOTATED else 0))
    v, f, i = np.concatenate(vertices), np.concatenate(faces), np.concatenate(ids)
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\nproperty float x\nproperty float y\n"
              f"property float z\nelement face {len(f)}\nproperty list uchar int vertex_indices\n"
              f"property int object_id\nend_header\n")
    records = np.zeros(len(f), dtype=[("n", "u1"), ("v", "<i4", 3), ("object_id", "<i4")])
    records["n"], records["v"], records["object_id"] = 3, f, i
    (folder / "room_semantic.ply").write_bytes(header.encode() + v.astype("<f4").tobytes() + records.tobytes())
    lines = ["ASCII 1.1", "H room a 0 0 0 0 0 3 2 1 0 1  0 0 0 0 0  -3 -2 -0.1 3.1 2 2  0 0 0 0 0",
             "L 0 1 a  0 0 0  -3 -2 -0.1 3.1 2 2  0 0 0 0 0",
             "R 0 0 0 0 l  0 0 0  -3 -2 -0.1 3.1 2 2  2.0  0 0 0 0",
             "C 0 2 floor 2 floor 0 0 0 0 0", "C 1 7 kitchen#cabinet 7 cabinet 0 0 0 0 0",
             "C 2 4 dining#table 5 table 0 0 0 0 0"]
    for category, name in enumerate(ANNOTATED):
        (x, y, z), (ex, ey, ez), *_rest = BOXES[name]
        lines.append(f"O {BOXES[name][4]} 0 {category}  {x} {y} {z}  1 0 0  0 1 0  {ex / 2} {ey / 2} {ez / 2}  "
                     "0 0 0 0 0 0 0 0")
    (folder / "room.house").write_text("\n".join(lines) + "\n")
    return folder / "room.glb"
