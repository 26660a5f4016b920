"""`navmem episodes`: sample VLMB Stage-1 move-to episodes (seed 001, A.1) into DIR/episodes.json.gz + frames."""

from __future__ import annotations

import argparse

import math

from navmem.errors import NavmemError

MAX_HOUSES = 100_000  # houses one command may sample: a longer range is a typo, refused before any work
MAX_SEED = 2**31 - 1
MAX_SEED_ARG = 2**63 - 1  # the sampling seed: any int numpy accepts

HELP = "sample move-to episodes (VLMB Stage 1) into DIR/episodes.json.gz and DIR/frames/"


def parse_house_range(text: str) -> range:
    """'A:B' -> range(A, B) (B excluded, as Python slices); a single 'A' means just house A.

    Bounded before anything is built from it: 0 <= A < B <= 2**31 - 1 and at most MAX_HOUSES houses.
    """
    parts = text.split(":")
    try:
        if len(parts) == 1:
            a = int(parts[0])
            b = a + 1
        elif len(parts) == 2:
            a, b = int(parts[0]), int(parts[1])
        else:
            raise ValueError
    except ValueError:
        raise NavmemError(f"--houses {text!r}: expected A:B with 0 <= A < B (house seeds A..B-1), e.g. 0:10") from None
    if a < 0 or b < 0 or a > MAX_SEED or b > MAX_SEED + 1:
        raise NavmemError(f"--houses {text!r}: house seeds must lie in 0..{MAX_SEED}")
    if b <= a:
        raise NavmemError(f"--houses {text!r} selects no house (B must be greater than A; B is excluded)")
    if b - a > MAX_HOUSES:
        raise NavmemError(f"--houses {text!r}: {b - a} houses is more than the {MAX_HOUSES} one run may sample")
    return range(a, b)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The verb's options."""
    parser.add_argument("--houses", required=True, help="house seeds A:B (B excluded), e.g. 0:20")
    parser.add_argument("--per-house", type=int, default=10, help="episodes per house (default 10)")
    parser.add_argument("--segments", type=int, default=1, help="segments per chained episode (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--split", default="all", choices=("train", "val_unseen", "all"),
                        help="keep only the houses of this split (seed %% 5 == 4 is val_unseen; default all)")
    parser.add_argument("--size", type=int, default=128, help="frame width and height in pixels (default 128)")
    parser.add_argument("--min-distance", type=float, default=3.0,
                        help="nearest goal, geodesic metres from the start (default 3, as A.1)")
    parser.add_argument("--max-distance", type=float, default=10.0,
                        help="farthest goal, geodesic metres from the start (default 10, as A.1)")


def run(args: argparse.Namespace) -> int:
    """Sample, write frames then the episodes file, print a per-house summary."""
    from navmem.data.moveto import (
        MAX_PER_HOUSE,
        MAX_SEGMENTS,
        MoveToConfig,
        houses_of_split,
        sample_moveto,
        write_moveto_dataset,
    )
    from navmem.scene.house import scene_id_for_seed

    # Every number is bounded before anything is sampled or allocated.
    houses = parse_house_range(args.houses)
    if not 1 <= args.per_house <= MAX_PER_HOUSE:
        raise NavmemError(f"--per-house must lie in 1..{MAX_PER_HOUSE}, got {args.per_house}")
    if not 1 <= args.segments <= MAX_SEGMENTS:
        raise NavmemError(f"--segments must lie in 1..{MAX_SEGMENTS}, got {args.segments}")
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
    from pathlib import Path

    config = MoveToConfig(size=args.size, min_distance=args.min_distance, max_distance=args.max_distance)
    # Frames go to disk house by house (only valid episodes have any); episodes.json.gz comes last.
    result = sample_moveto(scene_ids, args.per_house, args.segments, args.seed, config,
                           frames_dir=Path(args.out) / "frames")
    for r in result.reports:
        why = ", ".join(f"{k}: {v}" for k, v in sorted(r.rejected.items())) or "-"
        print(f"{r.scene_id} ({r.split}): {r.found}/{r.requested} episodes in {r.attempts} attempts"
              f" (rejected: {why})")
    if not result.episodes:
        raise NavmemError(f"no valid episode found in houses {args.houses} (split {args.split}); nothing written")
    path = write_moveto_dataset(args.out, result)
    wanted = len(scene_ids) * args.per_house
    print(f"wrote {len(result.episodes)}/{wanted} episodes ({args.segments} segment(s) each) from "
          f"{len(scene_ids)} house(s) to {path}")
    return 0

