"""The resumable runner on the plane double: resume, torn lines, worker counts, refusals, errors."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest
from eval_doubles import BACKEND, episode_set

from navmem.errors import NavmemError
from navmem.eval.runner import EvalConfig, evaluate, group_by_house
from navmem.sim.base import SimConfig
from navmem.tasks.episode import save_episodes

CONFIG = EvalConfig(agent="walker", seed=5, max_steps=200, sim=SimConfig(width=8, height=8))


@pytest.fixture(scope="module")
def episodes_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("eps") / "episodes.json.gz"
    save_episodes(path, episode_set())
    return path


@pytest.fixture(scope="module")
def reference(episodes_file, tmp_path_factory) -> tuple[Path, dict]:
    """An uninterrupted single-worker run."""
    out = tmp_path_factory.mktemp("ref") / "run"
    metrics = evaluate(episodes_file, out, CONFIG, workers=1, backend=BACKEND)
    return out, metrics


def ids_in(run: Path) -> list[str]:
    return [json.loads(line)["episode_id"] for line in (run / "results.jsonl").read_text().splitlines()]


def by_id(run: Path) -> dict[str, dict]:
    return {json.loads(line)["episode_id"]: json.loads(line) for line in (run / "results.jsonl").read_text().splitlines()}


def test_reference_run_files(episodes_file, reference):
    out, metrics = reference
    assert sorted(ids_in(out)) == sorted(e.episode_id for e in episode_set())
    assert metrics["num_episodes"] == 11 and metrics["num_chain_episodes"] == 3
    assert len(metrics["subgoal_success"]) == 3
    # Metrics recomputed by hand from the lines agree with metrics.json.
    rows = by_id(out)
    assert metrics["success_rate"] == pytest.approx(sum(r["success"] for r in rows.values()) / 11)
    assert metrics["spl"] == pytest.approx(sum(r["spl"] for r in rows.values()) / 11)
    assert json.loads((out / "metrics.json").read_text()) == metrics
    for key in ("seed", "episodes_sha256", "agent", "navmem_version", "success_rate_ci95", "navigation_error"):
        assert key in metrics
    required = {"episode_id", "success", "spl", "oracle_success", "navigation_error", "path_length",
                "shortest_path_length", "steps", "collisions", "trajectory", "subgoal_successes"}
    assert all(required <= set(r) for r in rows.values())
    report = (out / "report.md").read_text()
    assert "| success rate |" in report and "sub-goal 3 success" in report
    # Rerunning a finished run changes nothing.
    before = (out / "results.jsonl").read_bytes()
    assert evaluate(episodes_file, out, CONFIG, workers=1, backend=BACKEND) == metrics
    assert (out / "results.jsonl").read_bytes() == before


def test_resume_after_partial_run_matches_uninterrupted(episodes_file, reference, tmp_path):
    ref_out, ref_metrics = reference
    out = tmp_path / "run"
    assert evaluate(episodes_file, out, CONFIG, workers=1, backend=BACKEND, stop_after=4) is None
    assert len(ids_in(out)) == 4 and not (out / "metrics.json").exists()
    metrics = evaluate(episodes_file, out, CONFIG, workers=1, backend=BACKEND)
    ids = ids_in(out)
    assert len(ids) == len(set(ids)) == 11  # each episode exactly once
    assert metrics == ref_metrics
    assert by_id(out) == by_id(ref_out)


def test_torn_last_line_is_ignored_and_cut(episodes_file, reference, tmp_path):
    _, ref_metrics = reference
    out = tmp_path / "run"
    evaluate(episodes_file, out, CONFIG, workers=1, backend=BACKEND, stop_after=3)
    results = out / "results.jsonl"
    lines = results.read_bytes().splitlines(keepends=True)
    # Simulate a kill in the middle of writing the 3rd line.
    results.write_bytes(b"".join(lines[:2]) + lines[2][: len(lines[2]) // 2])
    metrics = evaluate(episodes_file, out, CONFIG, workers=1, backend=BACKEND)
    assert metrics == ref_metrics
    assert sorted(ids_in(out)) == sorted(e.episode_id for e in episode_set())


def test_two_workers_give_identical_metrics(episodes_file, reference, tmp_path):
    ref_out, _ = reference
    out = tmp_path / "run2"
    evaluate(episodes_file, out, CONFIG, workers=2, backend=BACKEND)
    assert (out / "metrics.json").read_bytes() == (ref_out / "metrics.json").read_bytes()
    assert by_id(out) == by_id(ref_out)


def test_parallel_stop_and_resume(episodes_file, reference, tmp_path):
    ref_out, _ = reference
    out = tmp_path / "run"
    assert evaluate(episodes_file, out, CONFIG, workers=2, backend=BACKEND, stop_after=5) is None
    evaluate(episodes_file, out, CONFIG, workers=2, backend=BACKEND)
    assert (out / "metrics.json").read_bytes() == (ref_out / "metrics.json").read_bytes()
    ids = ids_in(out)
    assert len(ids) == len(set(ids)) == 11


def test_refuses_to_mix_runs(episodes_file, tmp_path):
    out = tmp_path / "run"
    evaluate(episodes_file, out, CONFIG, workers=1, backend=BACKEND, stop_after=2)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    other = tmp_path / "other.json.gz"
    save_episodes(other, episode_set(n_single=5))
    with pytest.raises(NavmemError, match="refusing to mix runs.*episodes_sha256"):
        evaluate(other, out, CONFIG, workers=1, backend=BACKEND)
    with pytest.raises(NavmemError, match="refusing to mix runs.*agent"):
        evaluate(episodes_file, out, EvalConfig(agent="spinner", seed=5, max_steps=200, sim=CONFIG.sim),
                 backend=BACKEND)
    with pytest.raises(NavmemError, match="seed"):
        evaluate(episodes_file, out, EvalConfig(agent="walker", seed=6, max_steps=200, sim=CONFIG.sim),
                 backend=BACKEND)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_corrupt_complete_line_is_an_error(episodes_file, tmp_path):
    out = tmp_path / "run"
    evaluate(episodes_file, out, CONFIG, workers=1, backend=BACKEND, stop_after=2)
    results = out / "results.jsonl"
    results.write_text("{not json\n" + results.read_text())
    with pytest.raises(NavmemError, match=r"results.jsonl:1: corrupt result line"):
        evaluate(episodes_file, out, CONFIG, workers=1, backend=BACKEND)


@pytest.mark.parametrize(
    "content, agent, message",
    [
        (b"\x1f\x8b\x08\x00garbage", "walker", "truncated or corrupt"),
        (None, "nobody", "unknown agent 'nobody'; choose one of walker, spinner, jumper, crasher"),
        (gzip.compress(b'{"episodes": []}', mtime=0), "walker", "the episode list is empty"),
        (b'{"episodes": [{"episode_id": "x"}]}', "walker", "missing field"),
    ],
    ids=["corrupt-gzip", "unknown-agent", "empty-list", "missing-field"],
)
def test_bad_input_writes_nothing(episodes_file, tmp_path, content, agent, message):
    path = episodes_file
    if content is not None:
        path = tmp_path / "bad.json.gz"
        path.write_bytes(content)
    out = tmp_path / "run"
    with pytest.raises(NavmemError, match=message):
        evaluate(path, out, EvalConfig(agent=agent), backend=BACKEND)
    assert not out.exists()


def test_truncated_gzip_file(episodes_file, tmp_path):
    path = tmp_path / "cut.json.gz"
    path.write_bytes(episodes_file.read_bytes()[:-20])
    with pytest.raises(NavmemError, match="cut.json.gz"):
        evaluate(path, tmp_path / "run", CONFIG, backend=BACKEND)
    assert not (tmp_path / "run").exists()


def test_group_by_house_splits_only_when_needed():
    eps = episode_set()
    groups = group_by_house(eps, workers=2)
    assert len(groups) == 3 and all(len({e.scene_id for e in g}) == 1 for g in groups)
    one_house = [e for e in eps if e.scene_id == "house_00000"]
    split = group_by_house(one_house, workers=2)
    assert len(split) == 2 and sorted(e.episode_id for g in split for e in g) == sorted(e.episode_id for e in one_house)


@pytest.mark.parametrize("workers", [1, 2])
def test_agent_errors_surface(episodes_file, tmp_path, workers):
    sim = CONFIG.sim
    with pytest.raises(NavmemError, match="agent returned unknown action 'jump'"):
        evaluate(episodes_file, tmp_path / "j", EvalConfig("jumper", sim=sim), workers=workers, backend=BACKEND)
    # A bug is not bad input: it keeps its traceback (the worker's, for parallel runs).
    with pytest.raises((RuntimeError, ZeroDivisionError), match="agent bug"):
        evaluate(episodes_file, tmp_path / "c", EvalConfig("crasher", sim=sim), workers=workers, backend=BACKEND)
    assert not (tmp_path / "c" / "metrics.json").exists()


def test_concurrent_writer_is_refused(episodes_file, tmp_path):
    from navmem.eval.runfiles import run_lock

    out = tmp_path / "run"
    evaluate(episodes_file, out, CONFIG, workers=1, backend=BACKEND, stop_after=1)
    with run_lock(out):
        with pytest.raises(NavmemError, match="another navmem eval is writing"):
            evaluate(episodes_file, out, CONFIG, workers=1, backend=BACKEND)
    assert len(ids_in(out)) == 1
