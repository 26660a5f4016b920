"""`navmem bench {sim,memory,train,gpu,frames,probe,serve,agent}`: print benchmark figures as JSON.

Each benchmark module of `navmem.bench` defines `add_arguments(parser)` and `run(args) -> int`;
they import torch and transformers only inside `run`. Before a benchmark runs, its numeric
flags are checked against `BOUNDS` (an unbounded `--steps` or `--resolutions 1000000` would
allocate before failing) and its list flags parsed, so bad input ends with one line.
"""

from __future__ import annotations

import argparse
import importlib
import re

from navmem.errors import NavmemError

HELP = "run a benchmark and print one JSON line per measurement"

BENCHMARKS = {
    "sim": "navmem.bench.sim",
    "memory": "navmem.bench.memory",
    "train": "navmem.bench.train",
    "gpu": "navmem.bench.gpu",
    "frames": "navmem.bench.frames",
    "probe": "navmem.bench.probe",
    "serve": "navmem.bench.serve",
    "agent": "navmem.bench.agent_step",
}

# benchmark -> flag dest -> (lowest, highest) accepted value; None values (defaults) are not checked.
BOUNDS: dict[str, dict[str, tuple[float, float]]] = {
    "sim": {
        "steps": (1, 1_000_000),
        "seed": (0, 2**63 - 1),
        "repeats": (1, 1000),
        "field_runs": (0, 100_000),
        "follower_steps": (0, 1_000_000),
    },
    "memory": {
        "frames": (1, 100_000),
        "rates": (1, 64),
        "height": (16, 4096),
        "width": (16, 4096),
        "hidden": (8, 16384),
        "layers": (1, 256),
        "kv_heads": (1, 1024),
        "max_context_tokens": (1, 10_000_000),
        "max_mem_mb": (1, 10_000_000),
        "answer_tokens": (1, 4096),
        "repeats": (1, 1000),
        "distinct_frames": (1, 1000),
        "seed": (0, 2**63 - 1),
        "threads": (1, 1024),
    },
    "train": {"rates": (1, 64), "frames": (1, 100_000), "repeats": (1, 1000)},
    "gpu": {
        "rate": (1, 64),
        "train_frames": (1, 100_000),
        "decision_frames": (1, 100_000),
        "height": (16, 4096),
        "width": (16, 4096),
        "steps": (1, 1000),
        "repeats": (1, 1000),
        "answer_tokens": (1, 4096),
        "time_limit": (1, 86_400),
    },
    "frames": {"houses": (1, 1000), "episodes": (1, 1000), "size": (16, 2048), "steps": (1, 100_000)},
    "serve": {"clients": (1, 256), "steps": (1, 100_000), "rounds": (1, 100), "soak_steps": (1_000, 1_000_000),
              "size": (16, 512)},
    "agent": {
        "episode": (0, 10_000_000),
        "max_steps": (1, 100_000),
        "size": (16, 2048),
        "height": (16, 2048),
        "repeats": (1, 1000),
        "threads": (1, 1024),
    },
    "probe": {
        "frames": (1, 100_000),
        "fit_frames": (1, 100_000),
        "fit_patches": (1, 10_000_000),
        "bootstrap": (1, 100_000),
        "batch": (1, 4096),
        "seed": (0, 2**31 - 1),
    },
}
RESOLUTION_RANGE = (16, 2048)
_DEVICE = re.compile(r"^(auto|cpu|cuda(:\d+)?|mps)$")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One sub-command per benchmark."""
    sub = parser.add_subparsers(dest="benchmark", metavar="<benchmark>", required=True)
    for name, module_name in BENCHMARKS.items():
        module = importlib.import_module(module_name)
        bench_parser = sub.add_parser(name, help=module.__doc__.splitlines()[0])
        module.add_arguments(bench_parser)
        bench_parser.set_defaults(_bench_run=module.run)


def check_bench_args(args: argparse.Namespace) -> None:
    """NavmemError naming the flag for a value outside `BOUNDS` or a malformed list flag."""
    for dest, (lo, hi) in BOUNDS.get(args.benchmark, {}).items():
        value = getattr(args, dest, None)
        for v in value if isinstance(value, (list, tuple)) else [value]:
            if v is not None and not lo <= v <= hi:
                raise NavmemError(f"--{dest.replace('_', '-')} must lie in {lo:g}..{hi:g}, got {v:g}")
    if args.benchmark == "sim":
        parts = [p.strip() for p in str(args.resolutions).split(",") if p.strip()]
        try:
            sizes = [int(p) for p in parts]
        except ValueError:
            raise NavmemError(f"--resolutions {args.resolutions!r}: expected comma-separated integers") from None
        lo, hi = RESOLUTION_RANGE
        if not sizes or any(not lo <= s <= hi for s in sizes):
            raise NavmemError(f"--resolutions {args.resolutions!r}: each size must lie in {lo}..{hi}")
    if args.benchmark == "memory" and not _DEVICE.match(str(args.device)):
        raise NavmemError(f"--device {args.device!r}: expected auto, cpu, cuda, cuda:N or mps")


def run(args: argparse.Namespace) -> int:
    """Check the flags, then dispatch to the chosen benchmark."""
    check_bench_args(args)
    return int(args._bench_run(args) or 0)
