"""simulator speed: steps/s and render fps per renderer and resolution, geodesic field and follower times.

`navmem bench sim` prints one JSON line per measurement:

- per renderer (gl, numpy) and resolution (128, 224): `steps_per_s`, full embedded-simulator
  steps (move, collide, render RGB + depth + semantic), and `render_fps`, the renderer alone,
  in the same process, on the same poses the walk visited. The two passes alternate round by
  round (`--repeats` rounds, at least five): rates are medians over rounds with min and max beside
  them, and `step_over_render` is the median of the per-round ratios;
- `distance_field`: milliseconds for one geodesic distance field on a large (12-room) house, each
  from a different source so the grid's field cache never answers (median, min, max);
- `follower`: milliseconds per `ShortestPathFollower.next_action` while it drives the agent to
  goals, with and without the calls that build a new goal's field.

The measurements live in `navmem.bench.sim_timings` (they read the embedded backend's internals). The walk
is a seeded random walk with a realistic action mix (`RandomWalk`: mostly forward, turns
in short runs, turning away after a collision); it bumps into walls now and then, which exercises
the sliding collision path.
"""

from __future__ import annotations

import argparse
import json
import os
from typing import Any

from navmem.bench.timing import MIN_REPEATS

DEFAULT_RENDERERS = "gl,numpy"
DEFAULT_RESOLUTIONS = "128,224"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `navmem bench sim`."""
    parser.add_argument("--steps", type=int, default=500, help="simulator steps per renderer and resolution")
    parser.add_argument("--renderers", default=DEFAULT_RENDERERS, help="comma-separated: gl, numpy")
    parser.add_argument("--resolutions", default=DEFAULT_RESOLUTIONS, help="comma-separated square image sizes")
    parser.add_argument("--seed", type=int, default=0, help="house and walk seed")
    parser.add_argument("--repeats", type=int, default=MIN_REPEATS,
                        help=f"interleaved rounds of (simulator pass, renderer pass); at least {MIN_REPEATS}")
    parser.add_argument("--field-runs", type=int, default=10, help="distance fields to time on the large house")
    parser.add_argument("--follower-steps", type=int, default=300, help="follower calls to time")
    parser.add_argument("--json", action="store_true", help="JSON lines (the default output; kept for scripts)")


def _emit(record: dict[str, Any]) -> None:
    print(json.dumps(record), flush=True)


def run(args: argparse.Namespace) -> int:
    """Run every measurement and print JSON lines; a renderer that cannot start prints an error line."""
    from navmem.errors import NavmemError
    from navmem.scene.generate import generate_house
    from navmem.bench.sim_timings import bench_distance_field, bench_follower, bench_renderer

    renderers = [r.strip() for r in args.renderers.split(",") if r.strip()]
    for r in renderers:
        if r not in ("gl", "numpy"):
            raise NavmemError(f"--renderers: unknown renderer {r!r}; expected gl and/or numpy")
    try:
        resolutions = [int(r) for r in args.resolutions.split(",") if r.strip()]
    except ValueError:
        raise NavmemError(f"--resolutions {args.resolutions!r}: expected comma-separated integers") from None
    if args.steps < 1:
        raise NavmemError(f"--steps {args.steps}: expected at least 1")
    house = generate_house(args.seed)
    _emit({"bench": "sim", "measure": "setup", "house_seed": args.seed, "rooms": len(house.rooms),
           "boxes": sum(len(o.parts) for o in house.objects), "cpu_count": os.cpu_count()})
    status = 0
    for renderer in renderers:
        for res in resolutions:
            try:
                _emit(bench_renderer(house, renderer, res, args.steps, args.seed, args.repeats))
            except NavmemError as exc:  # e.g. no EGL here: report it, measure the rest
                _emit({"bench": "sim", "renderer": renderer, "resolution": res, "error": str(exc)})
                status = 1
    large = generate_house(args.seed, num_rooms=12)
    _emit(bench_distance_field(large, args.field_runs, args.seed))
    _emit(bench_follower(large, args.follower_steps, args.seed))
    return status
