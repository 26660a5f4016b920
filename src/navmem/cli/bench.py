"""`navmem bench {sim,memory}`: print benchmark figures as JSON lines.

Each benchmark module defines `add_arguments(parser)` and `run(args) -> int`; they load lazily
because the memory benchmark imports torch and transformers.
"""

from __future__ import annotations

import argparse
import importlib

HELP = "run a benchmark and print one JSON line per measurement"

BENCHMARKS = {
    "sim": "navmem.bench.sim",
    "memory": "navmem.bench.memory",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One sub-command per benchmark."""
    sub = parser.add_subparsers(dest="benchmark", metavar="<benchmark>", required=True)
    for name, module_name in BENCHMARKS.items():
        module = importlib.import_module(module_name)
        bench_parser = sub.add_parser(name, help=module.__doc__.splitlines()[0])
        module.add_arguments(bench_parser)
        bench_parser.set_defaults(_bench_run=module.run)


def run(args: argparse.Namespace) -> int:
    """Dispatch to the chosen benchmark."""
    return int(args._bench_run(args) or 0)
