"""Fixture run directories for `navmem report`: a Table 4 grid and an ablation grid, built from synthetic
episode results through the evaluation's own `metrics_summary`, so every figure has the real layout."""

from __future__ import annotations

import json
from pathlib import Path

from navmem.eval.runner import SPEC_FIELDS, metrics_summary
from navmem.tasks.metrics import EpisodeResult, SubgoalResult


def _config(options: dict[str, str] | None = None) -> dict:
    return {"seed": 0, "episodes_sha256": "0" * 64, **{k: None for k in SPEC_FIELDS}, "options": options or {}}


def _result(episode: int, outcomes: list[tuple[bool, bool]]) -> EpisodeResult:
    """An episode whose sub-goal k succeeds (or not) and is a revisit (or not) as `outcomes[k]` says."""
    subgoals = tuple(
        SubgoalResult(index=k, radius=1.0, stop_position=(0.0, 0.0, 0.0), distance_to_goal=0.5 if ok else 4.0,
                      min_distance_to_goal=0.5 if ok else 4.0, stopped=True, path_length=4.0, steps=20,
                      start_distance=2.0, revisit=revisit)
        for k, (ok, revisit) in enumerate(outcomes))
    return EpisodeResult(episode_id=f"ep{episode}", scene_id="house_00000", subgoals=subgoals,
                         trajectory=((0.0, 0.0, 0.0),), headings=(0.0,), collisions=0, steps=20 * len(outcomes),
                         shortest_path_length=2.0 * len(outcomes), agent_stats={"decisions": 10, "parsed": 9})


def _evaluation(path: Path, results: list[EpisodeResult], options: dict[str, str] | None = None) -> None:
    path.mkdir(parents=True)
    (path / "metrics.json").write_text(json.dumps(metrics_summary(results, _config(options))))
    if options is not None:
        (path / "run.json").write_text(json.dumps({"agent": "hiermem", "options": options}))


def _losses(run: Path, rows: list[dict]) -> None:
    run.mkdir(parents=True, exist_ok=True)
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def table4_runs(root: Path) -> Path:
    """r16_m50 evaluated with the memory kept and cleared, r64_m100 kept only, r4_m100 not evaluated yet."""
    kept = [_result(0, [(True, False), (True, True), (False, True)]), _result(1, [(False, False), (True, True)])]
    cleared = [_result(0, [(True, False), (False, True), (False, True)]), _result(1, [(False, False), (False, True)])]
    _evaluation(root / "r16_m50" / "eval_clear_false", kept)
    _evaluation(root / "r16_m50" / "eval_clear_true", cleared)
    _losses(root / "r16_m50", [{"step": 300, "loss": 1.0}, {"step": 300, "val_loss": 0.875}])
    _evaluation(root / "r64_m100" / "eval_clear_false", [_result(0, [(True, False), (True, True)])])
    _losses(root / "r64_m100", [{"step": 10, "loss": 2.0}])  # no held-out loss measured
    (root / "r4_m100").mkdir()  # trained, not evaluated yet: no row
    return root


def ablation_runs(root: Path) -> Path:
    """Four of the seven ablation cells evaluated; one with the argmax stop (no run.json), one with no loss log."""
    single = [_result(k, [(k % 3 == 0, False)]) for k in range(6)]
    _evaluation(root / "hm_tse" / "eval_a1", single, {"stop_threshold": "0.35"})
    _losses(root / "hm_tse", [{"step": 100, "loss": 1.5}, {"step": 100, "val_loss": 1.25},
                              {"step": 200, "val_loss": 1.125}, {"step": 200, "loss": 1.0}])
    _evaluation(root / "no_memory" / "eval_a1", single[:4], {"stop_threshold": "0.5"})
    _losses(root / "no_memory", [{"step": 200, "val_loss": 1.5}])
    _evaluation(root / "hm" / "eval_a1", single[1:])  # argmax stop: no run.json with options
    _losses(root / "hm", [{"step": 200, "val_loss": 1.0625}])
    _evaluation(root / "no_cv" / "eval_a1", single[2:], {"stop_threshold": "0.2"})  # no metrics.jsonl
    (root / "short_only").mkdir()  # trained, not evaluated: "(not run)"
    return root
