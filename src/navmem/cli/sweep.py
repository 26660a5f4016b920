"""`navmem sweep FILE --out OUT [--episodes E] [--data DIR] [--set key=value ...] [--dry-run]`: an experiment grid.

FILE is a sweep file (TOML; the format is in `navmem.train.sweep`, examples in `experiments/`): a
recipe to train, an optional calibration, evaluations, and the cells, each with its own `--set`
overrides. Each cell is a normal run into OUT/<cell>/, one after another; rerunning the same
command skips the finished stages and resumes an interrupted one. `--set` adds overrides to every
cell's training (after the cell's own). When the file names a report table, it is printed at the end.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

HELP = "run an experiment grid (a TOML file of cells of --set overrides) into OUT/<cell>/, resumable"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The sweep file, its output directory and the inputs its commands share."""
    parser.add_argument("file", help="the sweep file (TOML), e.g. experiments/hiermem_ablations.toml")
    parser.add_argument("--out", required=True, help="the grid's directory (rerun the same command to resume)")
    parser.add_argument("--episodes", default=None, help="the episodes file every evaluation runs on")
    parser.add_argument("--data", default=None, help="a dataset directory every training shares")
    parser.add_argument("--set", dest="assignments", action="append", default=[], metavar="KEY=VALUE",
                        help="an override added to every cell's training, e.g. --set train.steps=300")
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")


def run(args: argparse.Namespace) -> int:
    """Run (or resume, or print) the grid; then its table."""
    from navmem.errors import NavmemError
    from navmem.train.sweep import load_sweep, run_sweep

    sweep = load_sweep(args.file, tuple(args.assignments))
    absolute = {k: os.path.abspath(v) if v else None for k, v in (("episodes", args.episodes), ("data", args.data))}
    for name, path in absolute.items():
        if path and not os.path.exists(path):
            raise NavmemError(f"--{name} {path}: no such file or directory")
    out = Path(os.path.abspath(args.out))
    status = run_sweep(sweep, out, absolute["episodes"], absolute["data"], dry_run=args.dry_run,
                       log=lambda line: print(line if args.dry_run else f"navmem sweep: {line}",
                                              file=sys.stdout if args.dry_run else sys.stderr, flush=True))
    if status == 0 and not args.dry_run and sweep.report:
        from navmem.cli.report import table_of

        sys.stdout.write(table_of([out], None))
    return status
