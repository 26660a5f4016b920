"""`navmem train RECIPE --out RUN [--data DIR] [--minutes M] [--set key=value ...]`, `navmem train --list`,
and `navmem train --upgrade RUN` (a run's checkpoints from the flat layout of earlier versions into today's).

The same command resumes a killed or budget-stopped run from RUN/checkpoints/latest. Under
``accelerate launch --multi_gpu --num_processes N -m navmem.cli.main train ...`` it trains on N
processes (GPUs, or CPU processes over gloo). Bad input (an unknown recipe or ``--set`` key, a
value of the wrong type, ``--minutes 0``, a data directory that is not a dataset, a corrupt
checkpoint or one of another policy or config) is a one-line error, exit status 2, before anything
is written.
"""

from __future__ import annotations

import argparse
import json

from navmem.errors import NavmemError

HELP = "train a policy from a recipe into RUN (resumable; `--list` shows the recipes)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The recipe, the run directory, data, budget and overrides."""
    parser.add_argument("recipe", nargs="?", help="the recipe to train (see --list)")
    parser.add_argument("--list", action="store_true", help="print the recipes, one line each, and exit")
    parser.add_argument("--upgrade", metavar="RUN", default=None,
                        help="convert RUN's checkpoints from the flat layout of earlier versions, then exit")
    parser.add_argument("--out", help="run directory (rerun the same command to resume)")
    parser.add_argument("--data", default=None, help="a navmem dataset directory (default: generate one under RUN/data)")
    parser.add_argument("--minutes", type=float, default=None,
                        help="wall-clock budget for the training steps; a checkpoint is written when it runs out")
    parser.add_argument("--set", dest="assignments", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config field, e.g. --set train.lr=3e-4 --set policy.history=4")
    parser.add_argument("--show-config", action="store_true", help="print the resolved config as JSON and exit")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """List the recipes, or resolve one, apply --set, and train (or resume)."""
    from navmem.train.recipe import recipe_lines, resolve_recipe

    if args.list:
        print("\n".join(recipe_lines()))
        return 0
    if args.upgrade:
        from navmem.train.upgrade import upgrade_run

        steps = upgrade_run(args.upgrade)
        done = f"converted the checkpoints of steps {', '.join(map(str, steps))}" if steps else "already up to date"
        print(f"navmem train --upgrade {args.upgrade}: {done}")
        return 0
    if not args.recipe:
        raise NavmemError("give a recipe (navmem train --list shows them)")
    recipe = resolve_recipe(args.recipe)
    from navmem.config import parse_assignments
    from navmem.train.config import apply_overrides, run_config

    recipe = recipe.with_sections(apply_overrides(recipe.sections(), parse_assignments(args.assignments)))
    if args.show_config:
        print(json.dumps(run_config(recipe.sections()), indent=2, sort_keys=True))
        _describe(args.recipe, recipe)
        return 0
    if not args.out:
        raise NavmemError("--out RUN is required")
    if args.minutes is not None and not args.minutes > 0:
        raise NavmemError(f"--minutes must be > 0, got {args.minutes:g}")
    from navmem.train.loop import train

    result = train(recipe, args.out, data_dir=args.data, minutes=args.minutes, progress=not args.quiet)
    from accelerate import PartialState

    if PartialState().is_main_process:
        resumed = f", resumed from step {result.resumed_from}" if result.resumed_from else ""
        loss = f", last loss {result.loss:.4f}" if result.loss is not None else ""
        print(f"navmem train {recipe.name}: {result.stopped} at step {result.step}{resumed}{loss}; "
              f"checkpoint {result.checkpoint}; report {result.run_dir / 'report.md'}")
        if result.evaluation:
            print("evaluation: " + ", ".join(f"{k} {v:.4f}" if isinstance(v, float) else f"{k} {v}"
                                             for k, v in result.evaluation.items()))
    return 0


def _describe(name: str, recipe: object) -> None:
    """A recipe module's `describe(recipe)` (hardware estimates), on stderr so stdout stays JSON."""
    import importlib
    import sys

    from navmem.train.recipe import RECIPES

    describe = getattr(importlib.import_module(RECIPES[name][0]), "describe", None)
    if callable(describe):
        print(describe(recipe), file=sys.stderr)
