"""`navmem episodes`: sample VLMB Stage-1 move-to episodes (seed 001, A.1) into DIR/episodes.json.gz + frames."""

from __future__ import annotations

import argparse

from navmem.errors import NavmemError

HELP = "sample move-to episodes (VLMB Stage 1) into DIR/episodes.json.gz and DIR/frames/"


def parse_house_range(text: str) -> range:
    """'A:B' -> range(A, B) (B excluded, as Python slices); a single 'A' means just house A."""
    parts = text.split(":")
    try:
        if len(parts) == 1:
            a = int(parts[0])
            return range(a, a + 1)
        if len(parts) == 2:
            a, b = int(parts[0]), int(parts[1])
            if a < 0 or b < 0:
                raise ValueError
            return range(a, b)
    except ValueError:
        pass
    raise NavmemError(f"--houses {text!r}: expected A:B with 0 <= A (house seeds A..B-1), e.g. 0:10")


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
    from navmem.data.moveto import MoveToConfig, houses_of_split, sample_moveto, write_moveto_dataset

    houses = parse_house_range(args.houses)
    seeds = houses_of_split(houses, args.split)
    if not seeds:
        raise NavmemError(f"--houses {args.houses} --split {args.split}: no house to sample from")
    if args.per_house < 1:
        raise NavmemError(f"--per-house must be >= 1, got {args.per_house}")
    if args.segments < 1:
        raise NavmemError(f"--segments must be >= 1, got {args.segments}")
    if not 16 <= args.size <= 2048:
        raise NavmemError(f"--size must lie in 16..2048, got {args.size}")
    from pathlib import Path

    config = MoveToConfig(size=args.size, min_distance=args.min_distance, max_distance=args.max_distance)
    # Frames go to disk house by house (only valid episodes have any); episodes.json.gz comes last.
    result = sample_moveto(seeds, args.per_house, args.segments, args.seed, config,
                           frames_dir=Path(args.out) / "frames")
    for r in result.reports:
        why = ", ".join(f"{k}: {v}" for k, v in sorted(r.rejected.items())) or "-"
        print(f"house {r.house_seed:5d} ({r.split}): {r.found}/{r.requested} episodes in {r.attempts} attempts"
              f" (rejected: {why})")
    if not result.episodes:
        raise NavmemError(f"no valid episode found in houses {args.houses} (split {args.split}); nothing written")
    path = write_moveto_dataset(args.out, result)
    wanted = len(seeds) * args.per_house
    print(f"wrote {len(result.episodes)}/{wanted} episodes ({args.segments} segment(s) each) from "
          f"{len(seeds)} house(s) to {path}")
    return 0

