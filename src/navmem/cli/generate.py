"""`navmem generate {vlmb,frontier,lifelong,bc,vision}`: sharded, resumable training-data generation into a dataset store.

Each pipeline's options are built from the fields of its dataclass config (`--field-name VALUE`,
booleans as `--flag/--no-flag`, tuples as several values, the fields of a nested dataclass config as
`--field-sub-field`); only options given on the command line override the config's defaults, and
`--seed` sets its `seed`. `--houses A:B` names the scenes `house_0000A`..; `--ray auto|ADDRESS`
runs the workers on Ray (same output bytes). Rerunning the same command resumes a killed run,
rebuilding any finished shard found damaged; the closing summary gives kept and rejected counts
and samples per minute.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import typing
from dataclasses import dataclass
from typing import Any

from navmem.config import BadValue, parse_text, replace_fields, settings_of, unwrap_optional
from navmem.errors import NavmemError
from navmem.scene.splits import parse_houses

HELP = "generate a training dataset (vlmb, frontier, lifelong, bc or vision) into DIR, sharded by scene, resumable"

_SCALARS = (int, float, str)


@dataclass(frozen=True)
class ConfigOption:
    """One command-line option derived from one config field."""

    dest: str
    flag: str
    kind: type  # int, float, str or bool
    many: bool  # a tuple/list field: several values
    default: Any
    help: str
    bounds: tuple[Any, Any] | None = None  # the field's range (metadata "range"), checked as it is parsed

    def parse(self, text: str) -> Any:
        """One value of this option from its text, by `navmem.config` (the words of every `--set`)."""
        try:
            return parse_text(self.kind, text, self.bounds)
        except BadValue as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None


def _default(config_class: type, key: str) -> Any:
    value = config_class()  # every pipeline config builds from its defaults
    for part in key.split("."):
        value = getattr(value, part)
    return list(value) if isinstance(value, tuple) else value


def config_options(config_class: type) -> list[ConfigOption]:
    """The options of a dataclass config: its scalar, boolean and tuple-of-scalar fields except `seed`,
    and those of its nested dataclass fields (one level, dest "field__sub"); other fields keep defaults.
    Which fields count and how their text reads is `navmem.config.settings_of`'s."""
    options = []
    for key, setting in settings_of(config_class, skip=("seed",)).items():
        hint = unwrap_optional(setting.hint)[0]
        many = typing.get_origin(hint) in (tuple, list)
        kind = typing.get_args(hint)[0] if many and typing.get_args(hint) else hint
        if kind not in _SCALARS + (bool,) or (many and kind is bool):
            continue  # enums, literals, bool tuples: no flag (their defaults stand)
        default = _default(config_class, key)
        default = tuple(default) if isinstance(default, list) else default
        text = setting.help or key.rsplit(".", 1)[-1].replace("_", " ")
        dest = key.replace(".", "__")
        options.append(ConfigOption(dest, "--" + dest.replace("__", "-").replace("_", "-"), kind, many, default,
                                    f"{text} (default: {default})", setting.bounds))
    return options


def build_config(config_class: type, overrides: dict[str, Any], seed: int | None) -> Any:
    """The config with `overrides` (field, or "field__sub" of a nested config, -> value) and `seed`."""
    values = {key.replace("__", "."): tuple(v) if isinstance(v, list) else v for key, v in overrides.items()}
    if seed is not None:
        if "seed" not in {f.name for f in dataclasses.fields(config_class)}:
            raise NavmemError(f"{config_class.__name__} has no seed field; --seed does not apply")
        values["seed"] = seed
    return replace_fields(config_class(), values)


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--houses", required=True, help="house seeds A:B (B excluded), e.g. 0:100")
    parser.add_argument("--out", required=True, help="dataset directory (rerun the same command to resume)")
    parser.add_argument("--workers", type=int, default=1, help="workers, one simulator each (default 1)")
    parser.add_argument("--ray", default=None, metavar="auto|ADDRESS",
                        help="run the workers on Ray: 'auto' starts a local instance, ADDRESS joins a cluster "
                             "(needs pip install 'navmem[ray]'); default: local processes")
    parser.add_argument("--seed", type=int, default=None, help="sampling seed (default: the config's)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the closing summary as one JSON line too")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One sub-command per pipeline, each with the common options and those of its config."""
    from navmem.data.pipelines import PIPELINES, resolve_pipeline

    sub = parser.add_subparsers(dest="pipeline", metavar="{" + ",".join(PIPELINES) + "}", required=True)
    for name in PIPELINES:
        try:
            spec = resolve_pipeline(name)
        except NavmemError:
            spec = None  # not built in this install: the verb says so when run
        p = sub.add_parser(name, help=f"the {name} pipeline", argument_default=argparse.SUPPRESS)
        _common(p)
        if spec is None:
            continue
        group = p.add_argument_group(f"{spec.config_class.__name__} options")
        for opt in config_options(spec.config_class):
            if opt.kind is bool:
                group.add_argument(opt.flag, dest=opt.dest, action=argparse.BooleanOptionalAction, help=opt.help)
            else:
                group.add_argument(opt.flag, dest=opt.dest, type=opt.parse, nargs="+" if opt.many else None,
                                   metavar=opt.kind.__name__.upper(), help=opt.help)


def run(args: argparse.Namespace) -> int:
    """Build the config, generate (or resume), print the closing summary."""
    from navmem.data.generation import generate_dataset
    from navmem.data.pipelines import resolve_pipeline

    spec = resolve_pipeline(args.pipeline)
    houses = parse_houses(args.houses)
    workers = getattr(args, "workers", 1)
    if workers < 1:
        raise NavmemError(f"--workers must be >= 1, got {workers}")
    ray = getattr(args, "ray", None)
    given = vars(args)
    overrides = {o.dest: given[o.dest] for o in config_options(spec.config_class) if o.dest in given}
    config = build_config(spec.config_class, overrides, getattr(args, "seed", None))
    summary = generate_dataset(spec, houses, config, args.out, workers=workers, ray=ray,
                               progress=not getattr(args, "quiet", False))
    print(summary.format())
    if getattr(args, "json", False):
        print(json.dumps(summary.to_dict(), sort_keys=True))
    return 0
