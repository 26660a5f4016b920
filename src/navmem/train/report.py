"""Run outputs: RUN/metrics.jsonl, RUN/loss.png and RUN/report.md.

metrics.jsonl holds one JSON object a line: training rows ``{"step", "loss", "lr", "samples_per_s",
"epoch"}`` and held-out rows ``{"step", "val_loss"}``. It is appended to as training goes (a log,
flushed each line); on resume the rows past the checkpoint's step, written by the killed run after
its last checkpoint, are dropped (the file is rewritten atomically), so the log of a resumed run
has each step once. `samples_per_s` is the only wall-clock figure, and nothing compares it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from navmem.files import atomic_write_bytes

METRICS = "metrics.jsonl"
PLOT = "loss.png"
REPORT = "report.md"


class MetricsLog:
    """Append-only JSON-lines log of one run (written by the main process only)."""

    def __init__(self, run_dir: Path, resume_step: int) -> None:
        """Open RUN/metrics.jsonl, keeping only rows of steps <= `resume_step` (0: a fresh run)."""
        self.path = Path(run_dir) / METRICS
        rows = [r for r in read_metrics(self.path) if int(r.get("step", 0)) <= resume_step] if resume_step else []
        atomic_write_bytes(self.path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in rows).encode())
        self._handle = open(self.path, "a")  # noqa: SIM115 - held for the run

    def write(self, row: dict[str, Any]) -> None:
        """Append one row and flush it."""
        self._handle.write(json.dumps(row, sort_keys=True) + "\n")
        self._handle.flush()

    def close(self) -> None:
        """Close the file."""
        self._handle.close()


def read_metrics(path: Path) -> list[dict]:
    """The rows of a metrics.jsonl; a torn last line (a kill mid-write) is skipped."""
    if not Path(path).is_file():
        return []
    rows = []
    for line in Path(path).read_text().splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue
        if isinstance(row, dict):
            rows.append(row)
    return rows


def plot_losses(rows: list[dict], path: Path, title: str) -> None:
    """Training loss (and held-out loss where measured) against step, as a PNG (matplotlib, Agg)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train = [(r["step"], r["loss"]) for r in rows if "loss" in r]
    val = [(r["step"], r["val_loss"]) for r in rows if "val_loss" in r]
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    if train:
        ax.plot(*zip(*train), label="train loss", lw=1)
    if val:
        ax.plot(*zip(*val), "o-", label="held-out loss", ms=3)
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("loss")
    positive = [v for _, v in train + val if v > 0]
    if positive and max(positive) / min(positive) > 50:
        ax.set_yscale("log")  # overfitting curves span decades
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(Path(path), buf.getvalue())


def write_report(run_dir: Path, recipe: str, config: dict, config_hash: str, rows: list[dict],
                 checkpoint: str, evaluation: dict | None, stopped: str) -> Path:
    """RUN/report.md (and RUN/loss.png): what ran, how the loss went, the evaluation."""
    run_dir = Path(run_dir)
    plot_losses(rows, run_dir / PLOT, f"navmem train {recipe}")
    train = [r for r in rows if "loss" in r]
    val = [r for r in rows if "val_loss" in r]
    lines = [f"# navmem train {recipe}", "", f"- config hash: `{config_hash}`",
             f"- steps done: {train[-1]['step'] if train else 0} of {config['train']['steps']} ({stopped})",
             f"- checkpoint: `{checkpoint}`"]
    if train:
        lines.append(f"- training loss: first {train[0]['loss']:.4f}, last {train[-1]['loss']:.4f}, "
                     f"lowest {min(r['loss'] for r in train):.4f}")
    if val:
        lines.append(f"- held-out loss: first {val[0]['val_loss']:.4f}, last {val[-1]['val_loss']:.4f} "
                     f"(step {val[-1]['step']})")
    lines += ["", f"![loss curves]({PLOT})", ""]
    if evaluation:
        lines += ["## Evaluation", "", "| metric | value |", "| --- | --- |"]
        lines += [f"| {k} | {v:.4f} |" if isinstance(v, float) else f"| {k} | {v} |" for k, v in evaluation.items()]
        lines.append("")
    lines += ["## Config", "", "```json", json.dumps(config, indent=2, sort_keys=True), "```", ""]
    path = run_dir / REPORT
    atomic_write_bytes(path, "\n".join(lines).encode())
    return path
