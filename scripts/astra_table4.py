"""The Table 4 grid of scripts/astra_table4.sh as markdown: SR and SPL (95% intervals) per (rate, memory), and
revisit SPL with the memory kept vs cleared at every sub-task.

    python scripts/astra_table4.py OUT
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path


def cell(metrics: dict, key: str) -> str:
    mean, (lo, hi) = metrics[key], metrics[f"{key}_ci95"]
    return f"{mean:.3f} [{lo:.3f}, {hi:.3f}]"


def revisit_spl(metrics: dict) -> str:
    part = (metrics.get("subtasks") or {}).get("revisit") or {}
    return f"{part['spl']['mean']:.3f}" if part.get("count") else "n/a"


def main(root: Path) -> int:
    print("| rate | memory (frames) | SR [95%] | SPL [95%] | revisit SPL, memory kept | revisit SPL, cleared | parsed |")
    print("| ---: | ---: | --- | --- | ---: | ---: | ---: |")
    for run in sorted(root.glob("r*_m*"), key=lambda p: tuple(int(x) for x in re.findall(r"\d+", p.name))):
        kept, cleared = run / "eval_clear_false" / "metrics.json", run / "eval_clear_true" / "metrics.json"
        if not kept.is_file():
            continue
        m = json.loads(kept.read_text())
        c = json.loads(cleared.read_text()) if cleared.is_file() else None
        rate, memory = re.findall(r"\d+", run.name)
        parsed = (m.get("answers") or {}).get("parse_rate")
        print(f"| {rate}x | {memory} | {cell(m, 'success_rate')} | {cell(m, 'spl')} | {revisit_spl(m)} | "
              f"{revisit_spl(c) if c else 'n/a'} | {'n/a' if parsed is None else f'{parsed:.3f}'} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(Path(sys.argv[1] if len(sys.argv) > 1 else ".")))
