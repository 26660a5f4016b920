"""`navmem convert`: episodes between navmem and the habitat formats, losslessly.

    navmem convert IN OUT --from FORMAT --to FORMAT

FORMAT is one of navmem, vlnce-r2r, vlnce-rxr, objectnav, ovon, goat; ``--to lerobot`` exports a
navmem trajectory *dataset* (a `navmem generate` output, ``--from navmem``) to LeRobot's v3.0 layout. IN is an episodes file, a
split file with ``content/`` beside it, or a directory holding one; OUT is a new directory (a navmem
one holds episodes.json.gz and interop.json; a habitat one ``<name>.json.gz``, ``content/`` for
split formats, ``<name>_gt.json.gz`` when the input had ground truth). Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "convert episodes between navmem and VLN-CE R2R/RxR, ObjectNav, OVON and GOAT-Bench files"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of the verb."""
    from navmem.interop.convert import FORMATS

    parser.add_argument("input", type=Path, help="episodes file, split file, or a directory holding one")
    parser.add_argument("out", type=Path, help="new output directory")
    parser.add_argument("--from", dest="from_format", required=True, choices=FORMATS, help="the input's format")
    parser.add_argument("--to", dest="to_format", required=True, choices=FORMATS + ("lerobot",),
                        help="the output's format (lerobot: from a navmem dataset directory)")
    parser.add_argument("--fps", type=int, default=10, help="lerobot: frames per second of the timestamps")


def run(args: argparse.Namespace) -> int:
    """Convert and print a summary line."""
    from navmem.errors import NavmemError
    from navmem.interop.convert import convert

    if args.to_format == "lerobot":
        from navmem.interop.lerobot import export_lerobot

        if args.from_format != "navmem":
            raise NavmemError("--to lerobot exports a navmem dataset: use --from navmem")
        info = export_lerobot(args.input, args.out, fps=args.fps)
        print(json.dumps({k: info[k] for k in ("codebase_version", "total_episodes", "total_frames", "total_tasks")}
                         | {"out": str(args.out)}))
        return 0
    converted = convert(args.input, args.out, args.from_format, args.to_format)
    scenes = len({e.scene_id for e in converted.episodes})
    print(json.dumps({"episodes": len(converted.episodes), "scenes": scenes, "from": args.from_format,
                      "to": args.to_format, "out": str(args.out)}))
    return 0
