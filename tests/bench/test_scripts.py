"""The prepared benchmark scripts run: the GPU script's dry run on CPU, the CPU training-step table at toy size."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(*args: str) -> list[str]:
    done = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout.splitlines()


def _lifelong_result(episode: int, outcomes: list[tuple[bool, bool]]) -> object:
    """An episode whose sub-goal k succeeds (or not) and is a revisit (or not) as `outcomes[k]` says."""
    from navmem.tasks.metrics import EpisodeResult, SubgoalResult

    subgoals = tuple(
        SubgoalResult(index=k, radius=1.0, stop_position=(0.0, 0.0, 0.0), distance_to_goal=0.5 if ok else 4.0,
                      min_distance_to_goal=0.5 if ok else 4.0, stopped=True, path_length=4.0, steps=20,
                      start_distance=2.0, revisit=revisit)
        for k, (ok, revisit) in enumerate(outcomes))
    return EpisodeResult(episode_id=f"ep{episode}", scene_id="house_00000", subgoals=subgoals,
                         trajectory=((0.0, 0.0, 0.0),), headings=(0.0,), collisions=0, steps=20 * len(outcomes),
                         shortest_path_length=2.0 * len(outcomes), agent_stats={"decisions": 10, "parsed": 9})


def test_table4_rows_read_the_sub_tasks_and_the_held_out_loss(tmp_path: Path) -> None:
    from navmem.eval.runner import SPEC_FIELDS, metrics_summary

    config = {"seed": 0, "episodes_sha256": "0" * 64, **{k: None for k in SPEC_FIELDS}}
    run = tmp_path / "r16_m50"
    kept = [_lifelong_result(0, [(True, False), (True, True), (False, True)]),
            _lifelong_result(1, [(False, False), (True, True)])]
    cleared = [_lifelong_result(0, [(True, False), (False, True), (False, True)]),
               _lifelong_result(1, [(False, False), (False, True)])]
    for name, results in (("eval_clear_false", kept), ("eval_clear_true", cleared)):
        (run / name).mkdir(parents=True)
        (run / name / "metrics.json").write_text(json.dumps(metrics_summary(results, config)))
    rows = [{"step": 300, "loss": 1.0}, {"step": 300, "val_loss": 0.875}]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (tmp_path / "r4_m100").mkdir()  # trained, not evaluated yet: no row
    out = _run("scripts/astra_table4.py", str(tmp_path))
    assert len(out) == 3, out
    cells = [c.strip() for c in out[2].strip("|").split("|")]
    assert cells[:2] == ["16x", "50"]
    # 3 of 5 sub-tasks succeed; each success walks 4 m for a 2 m start distance: SPL 0.5 each
    assert cells[2].startswith("0.600 [") and cells[2].endswith("(n=5)")
    assert cells[3].startswith("0.300 [")
    assert cells[4] == "0.000"  # no episode has every sub-task right
    assert cells[5].startswith("0.333 [") and cells[5].endswith("(n=3)")  # revisits: 2 of 3 right, SPL 0.5
    assert cells[6].startswith("0.000 [") and cells[6].endswith("(n=3)")
    assert cells[7] == "0.900" and cells[8] == "0.875 (step 300)"
