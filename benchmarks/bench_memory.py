"""Thin script for `navmem bench memory` (same flags): python benchmarks/bench_memory.py --json [--quick]."""

from __future__ import annotations

import argparse
import sys

from navmem.bench import memory


def main(argv: list[str] | None = None) -> int:
    """Parse the memory benchmark's flags and run it."""
    parser = argparse.ArgumentParser(description=memory.__doc__.splitlines()[0])
    memory.add_arguments(parser)
    return memory.run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
