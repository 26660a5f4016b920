"""`navmem episodes`: sample evaluation episodes into DIR/episodes.json.gz (+ DIR/frames/).

Tasks: `moveto` (Move-to-Anything's VLMB Stage-1 move-to, A.1; a frame per segment), `objectnav` (find a
category by name, `tasks/objectnav.py`), `lifelong` (GOAT-style sub-tasks in a row,
`tasks/lifelong.py`; a frame per image goal) and `pointgoal` (geodesic point goals on one scene
file, `--scene`: an occupancy map .npy at `--cell-size`, or a GLB/glTF scene or stage config; the
episodes name it as `navmem.sim.scenes` ids, so `navmem eval` plays them); `objectnav` also samples
one annotated scene file (`--scene`, `--count`: HM3D or MP3D semantics beside it). Distances default per task.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from navmem.errors import NavmemError
from navmem.scene.splits import parse_house_range

MAX_SEED_ARG = 2**63 - 1  # the sampling seed: any int numpy accepts

HELP = "sample move-to, objectnav or lifelong episodes into DIR/episodes.json.gz and DIR/frames/"
TASKS = ("moveto", "objectnav", "lifelong", "pointgoal")
# (min, max) geodesic metres per task when the flags are not given
DEFAULT_DISTANCES = {"moveto": (3.0, 10.0), "objectnav": (5.0, 30.0), "lifelong": (2.0, 30.0), "pointgoal": (1.0, 30.0)}
MAX_POINT_GOALS = 10_000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The verb's options."""
    parser.add_argument("--task", default="moveto",
                        help=f"the task to sample: {', '.join(TASKS)} (default moveto)")
    parser.add_argument("--houses", default=None, help="house seeds A:B (B excluded), e.g. 0:20 (house tasks)")
    parser.add_argument("--scene", default=None,
                        help="pointgoal: the scene file, an occupancy map .npy or a .glb/.gltf/.stage_config.json; "
                             "objectnav: an annotated scene file (HM3D/MP3D semantics beside it)")
    parser.add_argument("--cell-size", type=float, default=0.1,
                        help="pointgoal: metres per cell of an occupancy map (default 0.1)")
    parser.add_argument("--count", type=int, default=100,
                        help="pointgoal, objectnav on --scene: episodes to sample (default 100)")
    parser.add_argument("--per-house", type=int, default=10, help="episodes per house (default 10)")
    parser.add_argument("--segments", type=int, default=1, help="moveto: segments per chained episode (default 1)")
    parser.add_argument("--subtasks", default="5:10",
                        help="lifelong: sub-tasks per episode, MIN:MAX inclusive or one number (default 5:10)")
    parser.add_argument("--revisit-share", type=float, default=0.4,
                        help="lifelong: share of sub-tasks after the first that return to an object seen earlier "
                             "(default 0.4)")
    parser.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--split", default="all", choices=("train", "val_unseen", "all"),
                        help="keep only the houses of this split (seed %% 5 == 4 is val_unseen; default all)")
    parser.add_argument("--size", type=int, default=128, help="frame width and height in pixels (default 128)")
    parser.add_argument("--min-distance", type=float, default=None,
                        help="nearest goal, geodesic metres from the start (defaults: moveto 3 as A.1, "
                             "objectnav 5, lifelong 2 from the previous sub-task's end)")
    parser.add_argument("--max-distance", type=float, default=None,
                        help="farthest goal, geodesic metres (defaults: moveto 10 as A.1, objectnav and lifelong 30)")


def parse_subtasks(text: str) -> tuple[int, int]:
    """'MIN:MAX' (inclusive) or 'N' -> (min, max), bounded by the lifelong sampler's limits."""
    from navmem.tasks.lifelong import MAX_SUBTASKS

    parts = text.split(":")
    try:
        lo, hi = (int(parts[0]), int(parts[-1])) if len(parts) in (1, 2) else (0, -1)
    except ValueError:
        lo, hi = 0, -1
    if not 1 <= lo <= hi <= MAX_SUBTASKS:
        raise NavmemError(f"--subtasks {text!r}: expected MIN:MAX with 1 <= MIN <= MAX <= {MAX_SUBTASKS}, e.g. 5:10")
    return lo, hi


def run(args: argparse.Namespace) -> int:
    """Check every flag, then sample the task's episodes and write them."""
    if args.task not in TASKS:
        raise NavmemError(f"--task {args.task!r}: no such task; choose one of {', '.join(TASKS)}")
    lo, hi = DEFAULT_DISTANCES[args.task]
    args.min_distance = lo if args.min_distance is None else args.min_distance
    args.max_distance = hi if args.max_distance is None else args.max_distance
    if args.task == "pointgoal":
        return _run_pointgoal(args)
    if args.task == "objectnav" and args.scene is not None:
        return _run_scene_objectnav(args)
    if args.scene is not None:
        raise NavmemError(f"--scene is a pointgoal and objectnav setting; --task {args.task} samples houses (--houses)")
    if args.houses is None:
        raise NavmemError(f"--task {args.task} needs --houses A:B")
    if args.task != "moveto":
        return _run_search_task(args)
    return _run_moveto(args)


def _run_pointgoal(args: argparse.Namespace) -> int:
    """Point goals on one scene file, named by its `navmem.sim.scenes` id."""
    from navmem.episode import save_episodes
    from navmem.sim.scenes import SceneRouter, floor_plan_scene_id, scene_file
    from navmem.tasks.pointgoal import sample_pointgoal

    if args.scene is None or args.houses is not None:
        raise NavmemError("--task pointgoal samples one scene file: give --scene PATH (and no --houses)")
    if not 1 <= args.count <= MAX_POINT_GOALS:
        raise NavmemError(f"--count must lie in 1..{MAX_POINT_GOALS}, got {args.count}")
    scene_id = floor_plan_scene_id(args.scene, args.cell_size) if args.scene.endswith(".npy") else args.scene
    if scene_file(scene_id) is None:
        raise NavmemError(f"--scene {args.scene!r}: expected an occupancy map .npy or a .glb/.gltf/"
                          ".stage_config.json scene")
    sim = SceneRouter(render=False)
    try:
        sim.load_scene(scene_id)
        episodes = sample_pointgoal(sim, args.count, args.seed, args.min_distance, args.max_distance)
    finally:
        sim.close()
    path = Path(args.out) / "episodes.json.gz"
    save_episodes(path, episodes)
    print(f"wrote {len(episodes)} pointgoal episodes on {scene_id} to {path}")
    return 0


def _run_scene_objectnav(args: argparse.Namespace) -> int:
    """Object goals on one annotated scene file (HM3D or MP3D semantics beside a GLB; `scene/semantics.py`)."""
    from navmem.episode import save_episodes
    from navmem.sim.base import SimConfig
    from navmem.sim.scenes import SceneRouter, scene_file
    from navmem.tasks import objectnav

    if args.houses is not None:
        raise NavmemError("--task objectnav --scene samples one scene file: give no --houses")
    if not 1 <= args.count <= objectnav.MAX_PER_HOUSE:
        raise NavmemError(f"--count must lie in 1..{objectnav.MAX_PER_HOUSE}, got {args.count}")
    if args.scene.endswith(".npy") or scene_file(args.scene) is None:
        raise NavmemError(f"--scene {args.scene!r}: objectnav needs a .glb/.gltf/.stage_config.json scene with "
                          "HM3D or MP3D annotations beside it (an occupancy map has no objects)")
    config = objectnav.ObjectNavConfig(size=args.size, min_distance=args.min_distance, max_distance=args.max_distance)
    sim = SceneRouter(SimConfig(width=args.size, height=args.size))
    try:
        sim.load_scene(args.scene)
        if not sim.scene_graph().objects:
            raise NavmemError(f"--scene {args.scene!r} has no annotated objects (no .semantic.txt or .house beside it)")
        episodes, report = objectnav.sample_house(sim, args.scene, args.count, args.seed, config)
    finally:
        sim.close()
    _print_reports([report])
    if not episodes:
        raise NavmemError(f"no valid objectnav episode found on {args.scene}; nothing written")
    path = Path(args.out) / "episodes.json.gz"
    save_episodes(path, episodes)
    print(f"wrote {len(episodes)}/{args.count} objectnav episodes on {args.scene} to {path}")
    return 0


def _check_common(args: argparse.Namespace, max_per_house: int) -> list[str]:
    """The flags every task shares, bounded before anything is sampled; the scene ids of the split."""
    from navmem.scene.house import scene_id_for_seed
    from navmem.scene.splits import houses_of_split

    houses = parse_house_range(args.houses)
    if not 1 <= args.per_house <= max_per_house:
        raise NavmemError(f"--per-house must lie in 1..{max_per_house}, got {args.per_house}")
    if not 0 <= args.seed <= MAX_SEED_ARG:
        raise NavmemError(f"--seed must lie in 0..{MAX_SEED_ARG}, got {args.seed}")
    if not 16 <= args.size <= 2048:
        raise NavmemError(f"--size must lie in 16..2048, got {args.size}")
    for flag, value in (("--min-distance", args.min_distance), ("--max-distance", args.max_distance)):
        if not math.isfinite(value):
            raise NavmemError(f"{flag} must be a finite number of metres, got {value}")
    scene_ids = houses_of_split([scene_id_for_seed(s) for s in houses], args.split)
    if not scene_ids:
        raise NavmemError(f"--houses {args.houses} --split {args.split}: no house to sample from")
    return scene_ids


def _print_reports(reports: list) -> None:
    for r in reports:
        why = ", ".join(f"{k}: {v}" for k, v in sorted(r.rejected.items())) or "-"
        print(f"{r.scene_id} ({r.split}): {r.found}/{r.requested} episodes in {r.attempts} attempts"
              f" (rejected: {why})")


def _run_search_task(args: argparse.Namespace) -> int:
    """objectnav or lifelong: sample (the settings checked first), then frames, then the episodes file."""
    from navmem.tasks import lifelong, objectnav

    if args.segments != 1:
        raise NavmemError(f"--segments is a moveto setting; --task {args.task} takes --subtasks for lifelong")
    module = objectnav if args.task == "objectnav" else lifelong
    scene_ids = _check_common(args, module.MAX_PER_HOUSE)
    if args.task == "objectnav":
        config = objectnav.ObjectNavConfig(size=args.size, min_distance=args.min_distance,
                                           max_distance=args.max_distance)
        result = objectnav.sample_objectnav(scene_ids, args.per_house, args.seed, config)
        _print_reports(result.reports)
        if not result.episodes:
            raise NavmemError(f"no valid episode found in houses {args.houses} (split {args.split}); nothing written")
        from navmem.episode import save_episodes

        path = Path(args.out) / "episodes.json.gz"
        save_episodes(path, result.episodes)
    else:
        lo, hi = parse_subtasks(args.subtasks)
        if not (math.isfinite(args.revisit_share) and 0.0 <= args.revisit_share <= 1.0):
            raise NavmemError(f"--revisit-share must lie in [0, 1], got {args.revisit_share}")
        config = lifelong.LifelongTaskConfig(size=args.size, min_subtasks=lo, max_subtasks=hi,
                                             revisit_share=args.revisit_share, min_distance=args.min_distance,
                                             max_distance=args.max_distance)
        result = lifelong.sample_lifelong(scene_ids, args.per_house, args.seed, config)
        _print_reports(result.reports)
        if not result.episodes:
            raise NavmemError(f"no valid episode found in houses {args.houses} (split {args.split}); nothing written")
        path = lifelong.write_lifelong_dataset(args.out, result)
    print(f"wrote {len(result.episodes)}/{len(scene_ids) * args.per_house} {args.task} episodes from "
          f"{len(scene_ids)} house(s) to {path}")
    return 0


def _run_moveto(args: argparse.Namespace) -> int:
    """Sample, write frames then the episodes file, print a per-house summary."""
    from navmem.data.pipelines.moveto import (
        MAX_PER_HOUSE,
        MAX_SEGMENTS,
        MoveToConfig,
        sample_moveto,
        write_moveto_dataset,
    )

    # Every number is bounded before anything is sampled or allocated.
    scene_ids = _check_common(args, MAX_PER_HOUSE)
    if not 1 <= args.segments <= MAX_SEGMENTS:
        raise NavmemError(f"--segments must lie in 1..{MAX_SEGMENTS}, got {args.segments}")
    config = MoveToConfig(size=args.size, min_distance=args.min_distance, max_distance=args.max_distance)
    # Frames go to disk house by house (only valid episodes have any); episodes.json.gz comes last.
    result = sample_moveto(scene_ids, args.per_house, args.segments, args.seed, config,
                           frames_dir=Path(args.out) / "frames")
    _print_reports(result.reports)
    if not result.episodes:
        raise NavmemError(f"no valid episode found in houses {args.houses} (split {args.split}); nothing written")
    path = write_moveto_dataset(args.out, result)
    wanted = len(scene_ids) * args.per_house
    print(f"wrote {len(result.episodes)}/{wanted} episodes ({args.segments} segment(s) each) from "
          f"{len(scene_ids)} house(s) to {path}")
    return 0

