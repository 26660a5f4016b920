"""A recipe's closed-loop evaluation of its own checkpoint: `navmem eval` in-process, the headline metrics kept.

Both CPU recipes end with one (`evaluate` of the recipe): the agent built from the checkpoint plays
held-out episodes through the same runner as `navmem eval`, into the run's folder, and the summary
keeps what `report.md` and `eval.json` show.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError

HEADLINE = ("num_episodes", "success_rate", "success_rate_ci95", "spl", "spl_ci95", "oracle_success_rate",
            "navigation_error")


def closed_loop(agent: str, checkpoint: Path, episodes: Path, out: Path, workers: int,
                options: dict[str, str] | None = None, extra: Sequence[str] = (), **eval_settings: Any) -> dict[str, Any]:
    """`navmem eval --agent AGENT --checkpoint CHECKPOINT [--set k=v ...]` on `episodes` into `out`.

    `extra` names further metrics to keep; `eval_settings` go to `EvalConfig` (max_steps, sim)."""
    from navmem.agents.base import AgentSpec
    from navmem.eval.config import EvalConfig
    from navmem.eval.runner import evaluate

    spec = AgentSpec(agent, checkpoint=str(Path(checkpoint).resolve()), options=dict(options or {}))
    metrics = evaluate(episodes, out, EvalConfig(agent=spec, **eval_settings), workers=workers, report_samples=2)
    if metrics is None:
        raise NavmemError(f"{out}: the closed-loop evaluation did not finish")
    summary = {k: metrics[k] for k in (*HEADLINE, *extra) if k in metrics}
    summary["eval_dir"] = str(out)
    return summary
