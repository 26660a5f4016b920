"""`navmem house`: generate one house and write its JSON, a top-down map and first-person views.

    navmem house --seed 3 --out DIR [--rooms N] [--views 4] [--size 256]

writes DIR/house.json, DIR/topdown.png (with the view points marked) and DIR/view_K.png. Views
stand near a room's edge and look at its centre, so they show the furniture; rooms with the most
objects come first.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from navmem.errors import NavmemError
from navmem.files import write_png
from navmem.sim.base import Navigable, SceneGraph

HELP = "generate a house: house.json, a top-down map and first-person views"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of the verb."""
    parser.add_argument("--seed", type=int, required=True, help="generator seed (the scene id is house_<seed>)")
    parser.add_argument("--out", type=Path, required=True, help="output directory (created if missing)")
    parser.add_argument("--rooms", type=int, default=None, help="number of rooms, 4..12 (default: drawn from the seed)")
    parser.add_argument("--views", type=int, default=4, help="first-person views to render (0 for none)")
    parser.add_argument("--size", type=int, default=256, help="width and height of each view in pixels")
    parser.add_argument("--px-per-m", type=float, default=40.0, help="scale of the top-down map")
    parser.add_argument("--renderer", default="auto", choices=("auto", "gl", "numpy"), help="view renderer")


MAX_SEED = 2**31 - 1  # house seeds are non-negative 31-bit integers (numpy's seed range, a portable int)
MAX_VIEWS = 64
MAX_SIZE = 2048
MAX_PX_PER_M = 400.0


def view_poses(graph: SceneGraph, sim: Navigable, count: int,
               rng: np.random.Generator) -> list[tuple[tuple[float, float, float], float]]:
    """`count` (position, heading) pairs: navigable points near a room's edge facing its centre."""
    furnished = {r.room_id: 0 for r in graph.rooms}
    for o in graph.objects:
        if not o.is_structural and o.room_id in furnished:
            furnished[o.room_id] += 1
    rooms = sorted(graph.rooms, key=lambda r: (-furnished[r.room_id], r.room_id))
    poses = []
    for k in range(count):
        room = rooms[k % len(rooms)]
        cx, cz = (room.bounds[0] + room.bounds[2]) / 2, (room.bounds[1] + room.bounds[3]) / 2
        best, best_d = None, -1.0
        for _ in range(400):
            p = sim.sample_navigable(rng)
            x0, z0, x1, z1 = room.bounds
            if not (x0 + 0.5 < p[0] < x1 - 0.5 and z0 + 0.5 < p[2] < z1 - 0.5):  # not in a doorway
                continue
            d = math.hypot(p[0] - cx, p[2] - cz)
            if d > best_d:
                best, best_d = p, d
        if best is None:  # no navigable point in this room: anywhere, looking at its room's centre
            best = sim.sample_navigable(rng)
            r = graph.room_at(best[0], best[2])
            if r is not None:
                cx, cz = (r.bounds[0] + r.bounds[2]) / 2, (r.bounds[1] + r.bounds[3]) / 2
        # heading h faces (-sin h, -cos h): solve for the direction to the centre
        heading = math.atan2(-(cx - best[0]), -(cz - best[2]))
        poses.append(((float(best[0]), float(best[1]), float(best[2])), heading))
    return poses


def check_arguments(args: argparse.Namespace) -> None:
    """Bound every number before anything is generated or allocated; NavmemError naming the flag."""
    if not 0 <= args.seed <= MAX_SEED:
        raise NavmemError(f"--seed must lie in 0..{MAX_SEED}, got {args.seed}")
    if not 0 <= args.views <= MAX_VIEWS:
        raise NavmemError(f"--views must be >= 0 and <= {MAX_VIEWS}, got {args.views}")
    if not 8 <= args.size <= MAX_SIZE:
        raise NavmemError(f"--size must lie in 8..{MAX_SIZE}, got {args.size}")
    if not (math.isfinite(args.px_per_m) and 0 < args.px_per_m <= MAX_PX_PER_M):
        raise NavmemError(f"--px-per-m must lie in (0, {MAX_PX_PER_M:g}], got {args.px_per_m}")
    if args.rooms is not None and not 4 <= args.rooms <= 12:
        raise NavmemError(f"--rooms must lie in 4..12, got {args.rooms}")


def run(args: argparse.Namespace) -> int:
    """Generate, save and render; prints the files written."""
    from navmem.scene.generate import generate_house
    from navmem.scene.topdown import render_topdown

    check_arguments(args)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    house = generate_house(args.seed, args.rooms)
    house.save(out / "house.json")
    markers = []
    topdown = None
    if args.views:
        # lazy: the simulator pulls in the renderer (moderngl) only when views are asked for
        from navmem.sim.base import AgentState, SimConfig
        from navmem.sim.embedded import embedded_factory

        sim = embedded_factory(SimConfig(width=args.size, height=args.size, renderer=args.renderer), house)()
        try:
            graph = sim.scene_graph()
            for k, (pos, heading) in enumerate(view_poses(graph, sim, args.views, np.random.default_rng(args.seed))):
                obs = sim.set_state(AgentState(pos, heading))
                write_png(out / f"view_{k}.png", obs.rgb)
                ahead = (pos[0] - 0.6 * math.sin(heading), pos[1], pos[2] - 0.6 * math.cos(heading))
                markers += [(ahead, (255, 140, 0), 3, "circle"), (pos, (30, 90, 230), 6, "circle")]
                print(out / f"view_{k}.png")
            topdown = sim.render_topdown(markers=markers, px_per_m=args.px_per_m, show_navigable=True, labels=True)
        finally:
            sim.close()
    if topdown is None:
        topdown = render_topdown(house, markers=markers, px_per_m=args.px_per_m, labels=True)
    write_png(out / "topdown.png", topdown)
    print(out / "house.json")
    print(out / "topdown.png")
    return 0
