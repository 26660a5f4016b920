"""Simulator benchmark: the same as `navmem bench sim` (see navmem.bench.sim); prints JSON lines.

Usage: python benchmarks/bench_sim.py [--steps N] [--renderers gl,numpy] [--resolutions 128,224]
"""

from __future__ import annotations

import argparse
import sys

from navmem.bench import sim


def main(argv: list[str] | None = None) -> int:
    """Parse the benchmark's options and run it."""
    parser = argparse.ArgumentParser(description=sim.__doc__.splitlines()[0])
    sim.add_arguments(parser)
    return sim.run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
