"""The resumable runner on the plane double: resume, torn lines, worker counts, refusals, errors."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest
from eval_doubles import BACKEND, episode_set

from navmem.episode import save_episodes
from navmem.errors import NavmemError
from navmem.eval.runner import EvalConfig, evaluate
from navmem.sim.base import SimConfig
from navmem.workers import TaskFailedError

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
    assert (out / "results.jsonl").read_bytes() == (reference[0] / "results.jsonl").read_bytes()


def test_two_workers_give_identical_metrics(episodes_file, reference, tmp_path):
    ref_out, _ = reference
    out = tmp_path / "run2"
    evaluate(episodes_file, out, CONFIG, workers=2, backend=BACKEND)
    assert (out / "metrics.json").read_bytes() == (ref_out / "metrics.json").read_bytes()
    assert (out / "results.jsonl").read_bytes() == (ref_out / "results.jsonl").read_bytes()


def test_parallel_stop_and_resume(episodes_file, reference, tmp_path):
    ref_out, _ = reference
    out = tmp_path / "run"
    assert evaluate(episodes_file, out, CONFIG, workers=2, backend=BACKEND, stop_after=5) is None
    evaluate(episodes_file, out, CONFIG, workers=2, backend=BACKEND)
    assert (out / "metrics.json").read_bytes() == (ref_out / "metrics.json").read_bytes()
    ids = ids_in(out)
    assert len(ids) == len(set(ids)) == 11
    # Written in one canonical order, so a stopped and resumed run has the uninterrupted bytes.
    assert (out / "results.jsonl").read_bytes() == (ref_out / "results.jsonl").read_bytes()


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


@pytest.mark.parametrize("workers", [1, 2])
def test_agent_errors_surface(episodes_file, tmp_path, workers):
    sim = CONFIG.sim
    with pytest.raises(NavmemError, match="agent returned unknown action 'jump'"):
        evaluate(episodes_file, tmp_path / "j", EvalConfig("jumper", sim=sim), workers=workers, backend=BACKEND)
    # A bug is not bad input: it is retried once, then reported by episode with its traceback.
    with pytest.raises(TaskFailedError, match=r"(?s)task '[cs]\d{3}' failed 2 times.*ZeroDivisionError: agent bug"):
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


def test_result_lines_are_strict_json_and_read_back_infinite_distances(reference, tmp_path):
    from navmem.eval.runfiles import append_record, read_results
    from navmem.tasks.metrics import EpisodeResult

    record = next(iter(by_id(reference[0]).values()))
    record["subgoals"][0]["distance_to_goal"] = float("inf")  # an end that cannot reach the goal
    record["navigation_error"] = float("inf")
    path = tmp_path / "results.jsonl"
    with open(path, "ab", buffering=0) as fh:
        append_record(fh, record)

    def refuse(token):
        raise ValueError(f"non-standard JSON token {token}")

    line = json.loads(path.read_text(), parse_constant=refuse)
    assert line["navigation_error"] == "Infinity"
    back = read_results(path, known_ids={record["episode_id"]}, repair=False)[record["episode_id"]]
    result = EpisodeResult.from_record(back)
    assert result.subgoals[0].distance_to_goal == float("inf")


_FULL_DISK = """
import resource, signal, sys
sys.path.insert(0, {here!r})
from eval_doubles import BACKEND
from navmem.eval.runner import EvalConfig, evaluate
from navmem.sim.base import SimConfig
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG, as on a full disk
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[3]), int(sys.argv[3])))
try:
    evaluate(sys.argv[1], sys.argv[2], EvalConfig("walker", seed=5, max_steps=200, sim=SimConfig(width=8, height=8)),
             backend=BACKEND)
except OSError as exc:  # the CLI reports it in one line
    print(exc.filename, exc.strerror)
"""


def test_a_full_disk_leaves_whole_result_lines_and_the_rerun_finishes(episodes_file, reference, tmp_path):
    import subprocess
    import sys

    out = tmp_path / "run"
    limit = len((reference[0] / "results.jsonl").read_bytes()) // 2  # room for about half the lines
    proc = subprocess.run([sys.executable, "-c", _FULL_DISK.format(here=str(Path(__file__).parent)),
                           str(episodes_file), str(out), str(limit)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("File too large")
    data = (out / "results.jsonl").read_bytes()
    assert data.endswith(b"\n") and 0 < data.count(b"\n") < 11  # whole lines only
    assert evaluate(episodes_file, out, CONFIG, workers=1, backend=BACKEND) == reference[1]
    assert (out / "results.jsonl").read_bytes() == (reference[0] / "results.jsonl").read_bytes()
