"""An experiment grid as a declared run: a TOML file of cells, each a normal run of navmem verbs.

A sweep file names what every cell runs (a recipe to train, a calibration, evaluations) and lists
the cells, each a name, a row label and its own `--set` overrides::

    report = "ablation"              # the `navmem report` table of the grid (optional)

    [train]                          # each cell trains this recipe into OUT/<cell>/
    recipe = "toy-cpu"
    set = ["train.steps=4"]          # every cell's overrides, before the cell's own
    args = ["--quiet"]               # more flags of `navmem train`
    data = true                      # pass the sweep's --data (a cell may say `data = false`)

    [calibrate]                      # then `navmem calibrate stop|target` on the cell's checkpoint
    what = "stop"
    args = ["--exclude-houses", "0:100"]

    [[eval]]                         # then each evaluation, into OUT/<cell>/<name>/
    name = "eval_a1"
    agent = "hiermem"
    set = ["stop_threshold={calibrate.stop_threshold}"]
    args = ["--workers", "1"]

    [[cell]]
    name = "hm_tse"
    label = "HM + TSE (the recipe's default)"
    set = []

An evaluation runs the cell's trained checkpoint, or its own `checkpoint` (`""`: none, for an agent
without one). A sweep without `[train]` gives each cell's overrides to its evaluations instead. In `[[eval]]` values, `{cell}` is the cell's directory,
`{episodes}` the sweep's `--episodes`, `{calibrate.KEY}` a field of the cell's calibration result
and `{KEY}` the value the cell's overrides give KEY (e.g. `max_frames={data.memory}`).

Cells run one after another, each stage a `navmem` command whose output goes to OUT/<cell>.<stage>.log.
The sweep is resumable: a stage that finished leaves OUT/.done/<cell>.<stage> (holding its command),
so a rerun skips it; a stage that was interrupted reruns with the same command, and that verb's own
resume takes it from where it stopped. A finished stage whose command the file now changes is
refused by name rather than silently kept. OUT/sweep.json records the cells (name, label,
overrides) and the report table, which is what `navmem report OUT` reads.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError
from navmem.files import atomic_write_json, atomic_write_text

PLAN = "sweep.json"
DONE = ".done"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_FIELD = re.compile(r"\{([A-Za-z0-9_.]+)\}")
_TOP_KEYS = {"report", "description", "train", "calibrate", "eval", "cell"}
_TRAIN_KEYS = {"recipe", "set", "args", "data"}
_CALIBRATE_KEYS = {"what", "args"}
_EVAL_KEYS = {"name", "agent", "checkpoint", "set", "args"}
_CELL_KEYS = {"name", "label", "set", "data"}


@dataclass(frozen=True)
class Cell:
    """One row of the grid: a directory name, the label of its row and its own `--set` overrides."""

    name: str
    label: str
    sets: tuple[str, ...] = ()
    data: bool = True


@dataclass(frozen=True)
class Stage:
    """One command of a cell: `navmem ARGS...`; `result` is the JSON file it leaves, read by later stages."""

    cell: str
    name: str
    args: tuple[str, ...]
    result: Path | None = None

    def line(self) -> str:
        """The command as a shell would take it."""
        return shlex.join(("navmem", *self.args))


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file."""

    path: Path
    cells: tuple[Cell, ...]
    train: dict[str, Any] | None = None
    calibrate: dict[str, Any] | None = None
    evals: tuple[dict[str, Any], ...] = ()
    report: str | None = None
    description: str = ""
    extra_sets: tuple[str, ...] = field(default=())


def _strings(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise NavmemError(f"{where}: expected a list of strings, got {value!r}")
    return tuple(value)


def _section(table: Any, keys: set[str], where: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise NavmemError(f"{where}: expected a table")
    unknown = sorted(set(table) - keys)
    if unknown:
        raise NavmemError(f"{where}: unknown key {unknown[0]!r} (expected one of {', '.join(sorted(keys))})")
    return table


def load_sweep(path: str | Path, extra_sets: tuple[str, ...] = ()) -> Sweep:
    """Read and check a sweep file; `extra_sets` are overrides added after every cell's own (the CLI's --set)."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise NavmemError(f"{path}: no such sweep file") from None
    except tomllib.TOMLDecodeError as exc:
        raise NavmemError(f"{path}: not valid TOML ({exc})") from None
    where = str(path)
    _section(raw, _TOP_KEYS, where)
    train = _section(raw["train"], _TRAIN_KEYS, f"{where} [train]") if "train" in raw else None
    if train is not None and not isinstance(train.get("recipe"), str):
        raise NavmemError(f"{where} [train]: `recipe` (a recipe name) is required")
    calibrate = _section(raw["calibrate"], _CALIBRATE_KEYS, f"{where} [calibrate]") if "calibrate" in raw else None
    if calibrate is not None and (train is None or calibrate.get("what") not in ("stop", "target")):
        raise NavmemError(f"{where} [calibrate]: needs [train] and `what` = \"stop\" or \"target\"")
    evals = tuple(_section(e, _EVAL_KEYS, f"{where} [[eval]] {k + 1}") for k, e in enumerate(raw.get("eval", [])))
    for k, e in enumerate(evals):
        if not isinstance(e.get("name"), str) or not _NAME.match(e["name"]) or not isinstance(e.get("agent"), str):
            raise NavmemError(f"{where} [[eval]] {k + 1}: `name` (a directory name) and `agent` are required")
    if train is None and not evals:
        raise NavmemError(f"{where}: a sweep needs [train] or at least one [[eval]]")
    cells = []
    for k, c in enumerate(raw.get("cell", [])):
        c = _section(c, _CELL_KEYS, f"{where} [[cell]] {k + 1}")
        name = c.get("name")
        if not isinstance(name, str) or not _NAME.match(name):
            raise NavmemError(f"{where} [[cell]] {k + 1}: `name` must be a directory name, got {name!r}")
        cells.append(Cell(name, str(c.get("label", name)), _strings(c.get("set", []), f"{where} cell {name} set"),
                          bool(c.get("data", True))))
    if not cells:
        raise NavmemError(f"{where}: no [[cell]]")
    names = [c.name for c in cells]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise NavmemError(f"{where}: cell {twice[0]!r} is listed twice")
    report = raw.get("report")
    if report is not None and not isinstance(report, str):
        raise NavmemError(f"{where}: `report` must be a table name")
    return Sweep(path, tuple(cells), train, calibrate, evals, report, str(raw.get("description", "")),
                 tuple(extra_sets))


def _fill(text: str, values: Callable[[str], str | None], where: str) -> str:
    def one(match: re.Match) -> str:
        value = values(match.group(1))
        if value is None:
            raise NavmemError(f"{where}: {{{match.group(1)}}} names nothing this cell sets")
        return value
    return _FIELD.sub(one, text)


def stages(sweep: Sweep, out: Path, cell: Cell, episodes: str | None, data: str | None,
           calibration: dict[str, Any] | None = None) -> list[Stage]:
    """The commands of one cell, in order. `calibration` is the cell's calibration result once it
    exists; before that (a dry run) `{calibrate.KEY}` stays as written."""
    run = out / cell.name
    sets = (*((sweep.train or {}).get("set", []) if sweep.train else ()), *cell.sets, *sweep.extra_sets)
    result: list[Stage] = []
    if sweep.train is not None:
        args = ["train", sweep.train["recipe"], "--out", str(run)]
        if data and sweep.train.get("data", True) and cell.data:
            args += ["--data", data]
        args += [a for s in sets for a in ("--set", s)]
        args += list(_strings(sweep.train.get("args", []), "[train] args"))
        result.append(Stage(cell.name, "train", tuple(args)))
    checkpoint = str(run / "checkpoints" / "latest")
    if sweep.calibrate is not None:
        source = data if data and sweep.train.get("data", True) and cell.data else str(run / "data")
        args = ["calibrate", sweep.calibrate["what"], checkpoint, source,
                *_strings(sweep.calibrate.get("args", []), "[calibrate] args")]
        from navmem.train.calibrate import calibration_path

        result.append(Stage(cell.name, "calibrate", tuple(args), calibration_path(run, sweep.calibrate["what"])))

    def value(key: str) -> str | None:
        if key == "cell":
            return str(run)
        if key == "episodes":
            return episodes
        if key.startswith("calibrate."):
            if calibration is None:
                return "{" + key + "}"
            got = calibration.get(key.split(".", 1)[1])
            return None if got is None else str(got)
        given = [s.split("=", 1)[1] for s in sets if "=" in s and s.split("=", 1)[0].strip() == key]
        return given[-1].strip() if given else None

    for e in sweep.evals:
        if episodes is None:
            raise NavmemError(f"{sweep.path}: its [[eval]] {e['name']} needs --episodes")
        where = f"{sweep.path} [[eval]] {e['name']} (cell {cell.name})"
        args = ["eval", "--agent", e["agent"], "--episodes", episodes, "--out", str(run / e["name"])]
        chosen = e.get("checkpoint", checkpoint if sweep.train is not None else None)
        if chosen:
            args += ["--checkpoint", _fill(str(chosen), value, where)]
        eval_sets = [*_strings(e.get("set", []), where)]
        if sweep.train is None:
            eval_sets += [*cell.sets, *sweep.extra_sets]
        args += [a for s in eval_sets for a in ("--set", _fill(s, value, where))]
        args += [_fill(a, value, where) for a in _strings(e.get("args", []), where)]
        result.append(Stage(cell.name, e["name"], tuple(args)))
    return result


def check_settings(sweep: Sweep) -> None:
    """Every cell's training overrides resolve against its recipe (an unknown key or a wrong value is
    refused, naming the cell, before any cell runs)."""
    if sweep.train is None:
        return
    from navmem.config import parse_assignments
    from navmem.train.config import apply_overrides
    from navmem.train.recipe import resolve_recipe

    recipe = resolve_recipe(sweep.train["recipe"])
    for cell in sweep.cells:
        sets = (*sweep.train.get("set", []), *cell.sets, *sweep.extra_sets)
        try:
            apply_overrides(recipe.sections(), parse_assignments(sets))
        except NavmemError as exc:
            raise NavmemError(f"{sweep.path}: cell {cell.name}: {exc}") from None


def plan_record(sweep: Sweep) -> dict[str, Any]:
    """What OUT/sweep.json holds: the file, the report table and the cells."""
    return {"sweep": str(sweep.path), "report": sweep.report, "description": sweep.description,
            "cells": [{"name": c.name, "label": c.label, "set": list(c.sets)} for c in sweep.cells]}


def read_plan(out: str | Path) -> dict[str, Any] | None:
    """OUT/sweep.json, or None when OUT is not a sweep's directory."""
    path = Path(out) / PLAN
    return json.loads(path.read_text()) if path.is_file() else None


def _done(out: Path, stage: Stage) -> Path:
    return out / DONE / f"{stage.cell}.{stage.name}"


def run_sweep(sweep: Sweep, out: str | Path, episodes: str | None = None, data: str | None = None,
              dry_run: bool = False, log: Callable[[str], None] = print,
              runner: Callable[[Stage, Path], int] | None = None) -> int:
    """Run (or resume) every cell's stages; 0 when all finished, 1 at the first failing stage.
    `dry_run` prints the commands and runs nothing."""
    out = Path(out)
    check_settings(sweep)
    if dry_run:
        for cell in sweep.cells:
            for stage in stages(sweep, out, cell, episodes, data):
                log(stage.line())
        return 0
    for cell in sweep.cells:  # every cell's commands resolve (and name a bad field) before anything runs
        stages(sweep, out, cell, episodes, data)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / PLAN, plan_record(sweep))
    (out / DONE).mkdir(exist_ok=True)
    run_stage = runner or _subprocess
    for cell in sweep.cells:
        calibration: dict[str, Any] | None = None
        for k in range(len(stages(sweep, out, cell, episodes, data))):
            # rebuilt each stage: an evaluation's command may read the calibration just written
            stage = stages(sweep, out, cell, episodes, data, calibration)[k]
            marker = _done(out, stage)
            if marker.is_file():
                if marker.read_text() != stage.line():
                    raise NavmemError(f"{out}: cell {cell.name}'s {stage.name} finished with another command "
                                      f"({marker.read_text()}); use a new --out or remove {out / cell.name}")
                log(f"{cell.name} {stage.name}: done before, skipped")
            else:
                status = run_stage(stage, out / f"{cell.name}.{stage.name}.log")
                if status != 0:
                    log(f"{cell.name} {stage.name}: failed (exit {status}); see {out / f'{cell.name}.{stage.name}.log'}")
                    return 1
                atomic_write_text(marker, stage.line())
                log(f"{cell.name} {stage.name}: done")
            if stage.result is not None:
                calibration = json.loads(stage.result.read_text())
    return 0


def _subprocess(stage: Stage, log_path: Path) -> int:
    """Run `navmem ARGS` in a child process (its own torch threads and memory), its output into `log_path`."""
    with open(log_path, "a") as log:
        log.write(f"$ {stage.line()}\n")
        log.flush()
        return subprocess.run([sys.executable, "-m", "navmem.cli.main", *stage.args], stdout=log,
                              stderr=subprocess.STDOUT).returncode
