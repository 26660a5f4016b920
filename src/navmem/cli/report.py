"""`navmem report PATH... [--table ablation|table4]`: an experiment grid's table, as markdown, from its runs.

Each PATH is a sweep's directory (it holds sweep.json: its cells become the rows, in the file's
order, with their labels and own overrides, and the sweep file names the table) or a run directory
(its row's label is its name; its overrides are not known and show as `-`). The column sets are in
`navmem.train.tables`: `ablation` (SR, SPL, oracle SR, stop threshold, held-out loss per setting)
and `table4` (compression rate x memory: lifelong sub-tasks, revisit SPL kept and cleared).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "print an experiment grid's table (ablation or table4) from its runs' metrics.json, as markdown"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The runs (or sweep directories) and the table."""
    from navmem.train.tables import TABLES

    parser.add_argument("paths", nargs="+", metavar="PATH", help="a sweep's --out directory, or a run directory")
    parser.add_argument("--table", choices=sorted(TABLES), default=None,
                        help="the column set (default: the one the sweep file names): "
                        + "; ".join(f"{name}, {table.description}" for name, table in sorted(TABLES.items())))


def table_of(paths: list[Path], table: str | None) -> str:
    """The markdown table of the rows `paths` hold (module doc)."""
    from navmem.errors import NavmemError
    from navmem.train.sweep import read_plan
    from navmem.train.tables import TABLES, Row

    rows: list[Row] = []
    for path in paths:
        if not path.is_dir():
            raise NavmemError(f"{path}: not a directory (expected a sweep's --out or a run directory)")
        plan = read_plan(path)
        if plan is None:
            rows.append(Row(path, path.name))
            continue
        rows += [Row(path / c["name"], c["label"], tuple(c["set"])) for c in plan["cells"]]
        table = table or plan.get("report")
    if table is None:
        raise NavmemError(f"--table is required (no sweep directory names one): {', '.join(sorted(TABLES))}")
    from navmem.train.tables import build_table

    return build_table(TABLES[table], rows)


def run(args: argparse.Namespace) -> int:
    """Print the table."""
    sys.stdout.write(table_of([Path(p) for p in args.paths], args.table))
    return 0
