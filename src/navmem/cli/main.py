"""`navmem <verb>`: one entry point, one module per verb, imported only when its verb runs.

Each verb module defines `HELP` (one line), `add_arguments(parser)` and `run(args) -> int`.
How every verb ends, whatever it does:

- bad input (a `NavmemError`, a flag argparse refuses, a NaN or out-of-range number, an unusable
  `--out`) prints one line on stderr and exits with status 2, before anything is written where
  that can be known beforehand;
- an OS error while working (disk full, permission denied) prints one line and exits 2;
- Ctrl-C prints one line and exits 130; every verb's output is resumable by rerunning it;
- after either of those two, the temporary files the verb had started under `--out` are removed,
  so nothing half-written stays (see `navmem.cli.outdir.TempSweep`);
- a closed stdout (`navmem bench sim | head -1`) ends quietly with status 141, as for SIGPIPE.
Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import sys
from typing import NoReturn

from navmem import __version__
from navmem.cli.argtypes import check_number
from navmem.cli.outdir import TempSweep, check_out_dir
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
    "train": "navmem.cli.train",
    "convert": "navmem.cli.convert",
    "scene": "navmem.cli.scene",
    "calibrate": "navmem.cli.calibrate",
    "sweep": "navmem.cli.sweep",
    "report": "navmem.cli.report",
    "serve": "navmem.cli.serve",
}

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a Ctrl-C
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, as `yes | head -1` ends


class OneLineParser(argparse.ArgumentParser):
    """argparse with its errors on one line (no usage block): `navmem VERB: error: ...`, status 2."""

    def error(self, message: str) -> NoReturn:
        """Print the one-line error and exit with status 2."""
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The top-level parser; only the verb being run (if any) loads its module and arguments."""
    parser = OneLineParser(prog="navmem", description="navmem: navigation agents with long visual memory")
    parser.add_argument("--version", action="version", version=f"navmem {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="<verb>")  # sub-parsers inherit OneLineParser
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for verb, module_name in VERBS.items():
        if verb == chosen:
            module = importlib.import_module(module_name)
            verb_parser = sub.add_parser(verb, help=module.HELP, description=module.HELP)
            module.add_arguments(verb_parser)
            verb_parser.set_defaults(_run=module.run)
        elif chosen is None or chosen not in VERBS:
            # the verb list itself (`navmem --help`, a mistyped verb): each verb's own one line, which
            # costs importing the verb modules (their heavy imports stay inside `run`)
            sub.add_parser(verb, help=importlib.import_module(module_name).HELP)
        else:
            sub.add_parser(verb)  # another verb runs: its module stays unloaded
    return parser


def check_args(args: argparse.Namespace) -> None:
    """Refuse parsed values no verb can use: NaN, infinities, huge numbers, negative seeds, a bad --out."""
    for dest, value in sorted(vars(args).items()):
        if dest.startswith("_"):
            continue
        problem = check_number("--" + dest.replace("__", "-").replace("_", "-"), value)
        if problem:
            raise NavmemError(problem)
    out = getattr(args, "out", None)
    if out is not None:
        check_out_dir(os.fspath(out))


def _os_error_line(exc: OSError, out: object) -> str:
    what = "disk full" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else (exc.strerror or type(exc).__name__)
    where = f" at {exc.filename}" if exc.filename else (f" under {out}" if out is not None else "")
    code = errno.errorcode.get(exc.errno or 0, "error")
    return f"{what}{where} ({code}); unfinished files were removed, rerun the same command to resume"


def _quiet_stdout() -> None:
    # The reader went away: later writes (and the interpreter's final flush) go nowhere, silently.
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    finally:
        os.close(devnull)


def _dispatch(argv: list[str]) -> int:
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return 0 if args.verb is None else EXIT_BAD_INPUT
    prefix = f"navmem {args.verb}"
    sweep = None
    try:
        check_args(args)
        out = getattr(args, "out", None)
        sweep = TempSweep(os.fspath(out)) if out is not None else None
        status = int(args._run(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handlers below
        return status
    except NavmemError as exc:
        # No sweep here: bad input found late is not a half-done write, and a refusal such as
        # "another navmem eval is writing this run directory" must not touch the other run's files.
        print(f"{prefix}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        _sweep(sweep)
        print(f"{prefix}: interrupted; rerun the same command to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        raise
    except OSError as exc:
        _sweep(sweep)
        print(f"{prefix}: error: {_os_error_line(exc, getattr(args, 'out', None))}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _sweep(sweep: TempSweep | None) -> None:
    if sweep is not None:
        sweep.remove_new()


def main(argv: list[str] | None = None) -> int:
    """Parse and dispatch; returns the process exit status (see the module doc)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return _dispatch(argv)
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
