"""The markdown tables of an experiment grid: one row per run, read from its files, in one of two column sets.

A grid's runs are training runs, each holding its evaluations in sub-directories (what `navmem sweep`
writes: `OUT/<cell>/` with `metrics.jsonl`, and `OUT/<cell>/<evaluation>/metrics.json`). A table is a
list of columns, each a header, an alignment and a function of the row's `Row`; `build_table` is the
one builder, and `TABLES` holds the two column sets:

- `ablation`: the memory ablations of Move-to-Anything (Tables 5-6 in shape): per setting, SR and SPL
  with their 95% intervals, the oracle SR, the calibrated stop threshold the evaluation ran with,
  the last held-out loss and the setting's own `--set` overrides. A cell not evaluated yet is listed
  as "(not run)".
- `table4`: AstraNav-Memory's Table 4 in shape: per (rate, memory), the lifelong sub-task SR and SPL
  (95% intervals; each sub-task counts once, as in GOAT-Bench), the episodes' SR, the revisit SPL
  with the memory kept and cleared at every sub-task, the share of answers that parse, and the
  held-out answer loss at the training's last step. A cell not evaluated yet has no row; rows are
  sorted by (rate, memory).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError
from navmem.train.report import METRICS, read_metrics


@dataclass(frozen=True)
class Row:
    """One run of a grid: its directory, the label its row shows and the `--set` overrides that made it."""

    run: Path
    label: str
    sets: tuple[str, ...] | None = None  # None: not known (a run given without its sweep)

    def evaluation(self, name: str) -> dict[str, Any] | None:
        """RUN/<name>/metrics.json, or None while that evaluation has not finished."""
        path = self.run / name / "metrics.json"
        return json.loads(path.read_text()) if path.is_file() else None

    def setting(self, key: str) -> str | None:
        """The value this row's overrides give `key` (the last one wins, as on a command line)."""
        values = [s.split("=", 1)[1] for s in self.sets or () if s.split("=", 1)[0].strip() == key]
        return values[-1].strip() if values else None


@dataclass(frozen=True)
class Column:
    """A header, its markdown alignment (`---` or `---:`) and the cell's text for a row."""

    header: str
    align: str
    text: Callable[[Row], str]
    kept_when_not_run: bool = False  # a "(not run)" row still shows it (the label, the overrides)


@dataclass(frozen=True)
class Table:
    """A column set: the evaluation a row is read from, and what becomes of a row not evaluated yet."""

    columns: tuple[Column, ...]
    evaluation: str
    not_run: str | None  # the text of a missing row's first other column; None: no row at all
    order: Callable[[Row], Any] | None = None
    description: str = field(default="")


def build_table(table: Table, rows: Sequence[Row]) -> str:
    """The markdown table of `rows` (a header, the alignment line, one line per row), newline-terminated."""
    lines = [_line([c.header for c in table.columns]), _line([c.align for c in table.columns])]
    for row in sorted(rows, key=table.order) if table.order else rows:
        if row.evaluation(table.evaluation) is not None:
            lines.append(_line([c.text(row) for c in table.columns]))
        elif table.not_run is not None:
            texts, said = [], False
            for c in table.columns:
                if c.kept_when_not_run:
                    texts.append(c.text(row))
                else:
                    texts.append("" if said else table.not_run)
                    said = True
            lines.append(_line(texts))
    return "".join(line + "\n" for line in lines)


def _line(cells: Sequence[str]) -> str:
    # an empty cell is one space wide: "| a | | b |"
    return "|" + "|".join(f" {c} " if c else " " for c in cells) + "|"


# ----------------------------------------------------------------------------------- shared figures
def interval(summary: dict) -> str:
    """`mean [lo, hi]` of an aggregate's {"mean", "ci95"}."""
    lo, hi = summary["ci95"]
    return f"{summary['mean']:.3f} [{lo:.3f}, {hi:.3f}]"


def held_out_losses(run: Path) -> list[tuple[int, float]]:
    """(step, val_loss) of RUN/metrics.jsonl's held-out rows, in file order."""
    return [(r["step"], r["val_loss"]) for r in read_metrics(run / METRICS) if "val_loss" in r]


# ----------------------------------------------------------------------------------- ablation
ABLATION_EVAL = "eval_a1"


def _ablation_metrics(row: Row) -> dict[str, Any]:
    metrics = row.evaluation(ABLATION_EVAL)
    assert metrics is not None  # build_table reads columns only of evaluated rows
    return metrics


def _rate_with_interval(key: str) -> Callable[[Row], str]:
    def text(row: Row) -> str:
        m = _ablation_metrics(row)
        lo, hi = m[f"{key}_ci95"]
        return f"{m[key]:.3f} [{lo:.3f}, {hi:.3f}]"
    return text


def _stop_threshold(row: Row) -> str:
    """The evaluation's stop threshold (its run.json's agent options), or 'argmax'."""
    path = row.run / ABLATION_EVAL / "run.json"
    options = json.loads(path.read_text()).get("options", {}) if path.is_file() else {}
    return str(options.get("stop_threshold", "argmax"))


def _last_loss(row: Row) -> str:
    losses = held_out_losses(row.run)
    return f"{losses[-1][1]:.3f}" if losses else "-"


def _own_sets(row: Row) -> str:
    return "-" if row.sets is None else f"`{' '.join(row.sets) or '(none)'}`"


ABLATION = Table(
    columns=(
        Column("setting", "---", lambda r: r.label, kept_when_not_run=True),
        Column("SR [95%]", "---", _rate_with_interval("success_rate")),
        Column("SPL [95%]", "---", _rate_with_interval("spl")),
        Column("oracle SR", "---", lambda r: f"{_ablation_metrics(r)['oracle_success_rate']:.3f}"),
        Column("stop threshold", "---", _stop_threshold),
        Column("held-out loss", "---", _last_loss),
        Column("`--set`", "---", _own_sets, kept_when_not_run=True),
    ),
    evaluation=ABLATION_EVAL,
    not_run="(not run)",
    description="memory ablations: SR, SPL, oracle SR, stop threshold, held-out loss per setting",
)


# ----------------------------------------------------------------------------------- table 4
KEPT, CLEARED = "eval_clear_false", "eval_clear_true"


def rate_and_memory(row: Row) -> tuple[int, int]:
    """(compression rate, memory frames): the row's `policy.rate` and `data.memory` overrides, or its
    directory's name `r<rate>_m<memory>`."""
    rate, memory = row.setting("policy.rate"), row.setting("data.memory")
    if rate is not None and memory is not None:
        return int(rate), int(memory)
    numbers = re.findall(r"\d+", row.run.name)
    if len(numbers) != 2:
        raise NavmemError(f"{row.run}: no policy.rate and data.memory overrides, and the name is not r<rate>_m<memory>")
    return int(numbers[0]), int(numbers[1])


def _subtasks(metrics: dict, part: str) -> dict:
    return (metrics.get("subtasks") or {}).get(part) or {"count": 0}


def _revisit_spl(metrics: dict | None) -> str:
    if metrics is None:
        return "n/a"
    part = _subtasks(metrics, "revisit")
    return f"{interval(part['spl'])} (n={part['count']})" if part["count"] else "n/a"


def _kept(row: Row) -> dict[str, Any]:
    metrics = row.evaluation(KEPT)
    assert metrics is not None  # build_table reads columns only of evaluated rows
    return metrics


def _subtask_sr(row: Row) -> str:
    every = _subtasks(_kept(row), "all")
    return f"{interval(every['success'])} (n={every['count']})" if every["count"] else "n/a"


def _subtask_spl(row: Row) -> str:
    every = _subtasks(_kept(row), "all")
    return interval(every["spl"]) if every["count"] else "n/a"


def _parsed(row: Row) -> str:
    parsed = (_kept(row).get("answers") or {}).get("parse_rate")
    return "n/a" if parsed is None else f"{parsed:.3f}"


def _loss_at_step(row: Row) -> str:
    losses = held_out_losses(row.run)
    return f"{losses[-1][1]:.3f} (step {losses[-1][0]})" if losses else "n/a"


TABLE4 = Table(
    columns=(
        Column("rate", "---:", lambda r: f"{rate_and_memory(r)[0]}x"),
        Column("memory (frames)", "---:", lambda r: str(rate_and_memory(r)[1])),
        Column("sub-task SR [95%]", "---", _subtask_sr),
        Column("sub-task SPL [95%]", "---", _subtask_spl),
        Column("episode SR", "---:", lambda r: f"{_kept(r)['success_rate']:.3f}"),
        Column("revisit SPL, memory kept", "---", lambda r: _revisit_spl(_kept(r))),
        Column("revisit SPL, cleared", "---", lambda r: _revisit_spl(r.evaluation(CLEARED))),
        Column("parsed", "---:", _parsed),
        Column("held-out loss", "---:", _loss_at_step),
    ),
    evaluation=KEPT,
    not_run=None,
    order=rate_and_memory,
    description="compression rate x memory: lifelong sub-task SR/SPL, revisit SPL kept/cleared, parsed, loss",
)

TABLES: dict[str, Table] = {"ablation": ABLATION, "table4": TABLE4}
