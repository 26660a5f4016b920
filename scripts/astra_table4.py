"""The Table 4 grid of scripts/astra_table4.sh as markdown: per (rate, memory), the lifelong sub-task SR and
SPL (95% intervals; each sub-task counts once, as in GOAT-Bench), the episodes' SR, the revisit SPL with the
memory kept and cleared at every sub-task, the share of answers that parse, and the held-out answer loss at
the training's last step.

    python scripts/astra_table4.py OUT
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path


def interval(summary: dict) -> str:
    lo, hi = summary["ci95"]
    return f"{summary['mean']:.3f} [{lo:.3f}, {hi:.3f}]"


def subtasks(metrics: dict, part: str) -> dict:
    return (metrics.get("subtasks") or {}).get(part) or {"count": 0}


def revisit_spl(metrics: dict | None) -> str:
    if metrics is None:
        return "n/a"
    part = subtasks(metrics, "revisit")
    return f"{interval(part['spl'])} (n={part['count']})" if part["count"] else "n/a"


def held_out_loss(run: Path) -> str:
    """The last `val_loss` row of RUN/metrics.jsonl (n/a when the training measured none)."""
    from navmem.train.report import METRICS, read_metrics

    vals = [(r["step"], r["val_loss"]) for r in read_metrics(run / METRICS) if "val_loss" in r]
    return f"{vals[-1][1]:.3f} (step {vals[-1][0]})" if vals else "n/a"


def cell_of(run: Path) -> tuple[int, int]:
    """(rate, memory) from a cell's directory name, `r<rate>_m<memory>`."""
    rate, memory = (int(x) for x in re.findall(r"\d+", run.name))
    return rate, memory


def row(run: Path) -> str | None:
    kept, cleared = run / "eval_clear_false" / "metrics.json", run / "eval_clear_true" / "metrics.json"
    if not kept.is_file():
        return None
    m = json.loads(kept.read_text())
    c = json.loads(cleared.read_text()) if cleared.is_file() else None
    rate, memory = cell_of(run)
    every = subtasks(m, "all")
    sub_sr = f"{interval(every['success'])} (n={every['count']})" if every["count"] else "n/a"
    sub_spl = interval(every["spl"]) if every["count"] else "n/a"
    parsed = (m.get("answers") or {}).get("parse_rate")
    return (f"| {rate}x | {memory} | {sub_sr} | {sub_spl} | {m['success_rate']:.3f} | {revisit_spl(m)} | "
            f"{revisit_spl(c)} | {'n/a' if parsed is None else f'{parsed:.3f}'} | {held_out_loss(run)} |")


def main(root: Path) -> int:
    print("| rate | memory (frames) | sub-task SR [95%] | sub-task SPL [95%] | episode SR | revisit SPL, memory kept "
          "| revisit SPL, cleared | parsed | held-out loss |")
    print("| ---: | ---: | --- | --- | ---: | --- | --- | ---: | ---: |")
    for run in sorted(root.glob("r*_m*"), key=cell_of):
        line = row(run)  # None until the cell's kept-memory evaluation is written
        if line is not None:
            print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(Path(sys.argv[1] if len(sys.argv) > 1 else ".")))
