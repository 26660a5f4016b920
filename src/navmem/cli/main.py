"""`navmem <verb>`: one entry point, one module per verb, imported only when its verb runs.

Each verb module defines `HELP` (one line), `add_arguments(parser)` and `run(args) -> int`.
A `NavmemError` (bad input) prints as one line on stderr and exits with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from navmem import __version__
from navmem.errors import NavmemError

# verb -> module; modules import lazily so `navmem --help` stays fast and torch loads only for model verbs.
VERBS: dict[str, str] = {
    "house": "navmem.cli.house",
    "episodes": "navmem.cli.episodes",
    "eval": "navmem.cli.evaluate",
    "demo": "navmem.cli.demo",
    "bench": "navmem.cli.bench",
    "generate": "navmem.cli.generate",
    "primitives": "navmem.cli.primitives",
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The top-level parser; only the verb being run (if any) loads its module and arguments."""
    parser = argparse.ArgumentParser(prog="navmem", description="navmem: navigation agents with long visual memory")
    parser.add_argument("--version", action="version", version=f"navmem {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="<verb>")
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for verb, module_name in VERBS.items():
        if verb == chosen:
            module = importlib.import_module(module_name)
            verb_parser = sub.add_parser(verb, help=module.HELP, description=module.HELP)
            module.add_arguments(verb_parser)
            verb_parser.set_defaults(_run=module.run)
        else:
            sub.add_parser(verb, help=f"(see navmem {verb} --help)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse and dispatch; returns the process exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return 0 if args.verb is None else 2
    try:
        return int(args._run(args) or 0)
    except NavmemError as exc:
        print(f"navmem {args.verb}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
