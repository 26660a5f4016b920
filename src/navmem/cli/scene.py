"""`navmem scene`: any scene's top-down map and its navigable islands, as one JSON line.

    navmem scene PATH [--cell-size M] --out DIR

PATH is a navmem house (a seed, or a scene id ``house_00042``), an occupancy map ``.npy`` whose
True cells are navigable (habitat's ``get_topdown_view``; `--cell-size` metres per cell, 0.1 for
habitat's test maps), or a glTF/GLB scene or habitat stage config (walkable floor from the mesh at
`--cell-size`; views rendered). Writes DIR/topdown.png (islands in colour, largest first), for
meshes DIR/view_K.png (first-person RGB | depth, | semantic ids where the scene has HM3D or MP3D
annotations), and prints ``{"scene", "floors", "islands": [{"area_m2", "radius_m"}], "bounds",
"objects", "categories"}`` (objects: the scene graph's, annotated or generated).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

from navmem.errors import NavmemError

HELP = "a scene's top-down map and islands (a navmem house, or an occupancy map .npy)"
TARGET_PX_PER_M = 40.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of the verb."""
    parser.add_argument("path", help="a house seed or scene id, or an occupancy map .npy")
    parser.add_argument("--cell-size", type=float, default=0.1, help="metres per map cell (occupancy maps)")
    parser.add_argument("--out", type=Path, required=True, help="output directory (created if missing)")


def open_scene(path: str, cell_size: float):  # noqa: ANN201 - a Simulator
    """The navigation-only simulator of `path` (module doc)."""
    from navmem.sim.base import SimConfig

    if path.endswith(".npy"):
        from navmem.sim.floorplan import FloorPlanSimulator

        return FloorPlanSimulator.from_map(Path(path), cell_size)
    if path.endswith((".glb", ".gltf", ".json")):
        from navmem.sim.floorplan import FloorPlanSimulator

        return FloorPlanSimulator.from_mesh(Path(path), SimConfig(grid_cell=cell_size))
    match = re.fullmatch(r"(?:house_)?(\d{1,10})", path)
    if match is None:
        suffix = Path(path).suffix or path
        raise NavmemError(f"scene {path!r}: expected a house seed, a house_NNNNN id, an occupancy map .npy, "
                          f"or a .glb/.gltf scene or stage config .json (not {suffix})")
    from navmem.scene.house import scene_id_for_seed
    from navmem.sim.embedded import navigation_factory

    sim = navigation_factory(SimConfig())()
    sim.load_scene(scene_id_for_seed(int(match.group(1))))
    return sim


def _write_views(sim, out: Path, count: int = 3) -> None:  # noqa: ANN001 - a FloorPlanSimulator
    """First-person RGB | depth views from points of the main island, evenly turned."""
    from navmem.files import write_png
    from navmem.sim.base import AgentState

    rng = np.random.default_rng(0)
    for k in range(count):
        obs = sim.set_state(AgentState(sim.sample_navigable(rng, island=0), 2.0 * np.pi * k / count))
        depth = (255.0 * obs.depth / max(float(obs.depth.max()), 1e-6)).astype(np.uint8)
        panels = [obs.rgb, np.repeat(depth[..., None], 3, axis=2)]
        if getattr(sim, "objects", ()):  # annotated scenes: each object id in its own colour, unannotated black
            ids = obs.semantic.astype(np.int64)
            colours = np.stack([(ids * 97) % 200 + 55, (ids * 57) % 200 + 55, (ids * 31) % 200 + 55], axis=-1)
            panels.append(np.where(ids[..., None] >= 0, colours, 0).astype(np.uint8))
        write_png(out / f"view_{k}.png", np.concatenate(panels, axis=1))


def run(args: argparse.Namespace) -> int:
    """Open the scene, write its map, print its summary."""
    from navmem.files import write_png

    if not args.cell_size > 0:
        raise NavmemError(f"--cell-size must be > 0, got {args.cell_size}")
    sim = open_scene(str(args.path), float(args.cell_size))
    args.out.mkdir(parents=True, exist_ok=True)
    write_png(args.out / "topdown.png", sim.render_islands(TARGET_PX_PER_M))
    if getattr(sim, "renderer", None) is not None:
        _write_views(sim, args.out)
    lo, hi = sim.bounds()
    objects = sim.scene_graph().objects
    sim.close()
    print(json.dumps({"scene": str(args.path), "floors": len(getattr(sim, "scene_floors", sim.floor_heights())),
                      "islands": [{"area_m2": round(i.area_m2, 4), "radius_m": round(i.radius_m, 4)}
                                  for i in sim.islands()],
                      "bounds": [list(lo), list(hi)], "objects": len(objects),
                      "categories": sorted({o.category for o in objects}), "topdown": str(args.out / "topdown.png")}))
    return 0
