"""The harness on the embedded simulator and the baseline agents, and the kill -9 scenario."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("navmem.sim.embedded")
pytest.importorskip("navmem.scene.generate")
pytest.importorskip("navmem.agents.factory")

from navmem.eval.runner import EvalConfig, evaluate  # noqa: E402
from navmem.sim.base import SimConfig  # noqa: E402

SMALL = SimConfig(width=32, height=32)
ROOT = Path(__file__).resolve().parents[2]


def lines_of(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "results.jsonl").read_text().splitlines()]


def test_oracle_succeeds_with_high_spl_and_report_pictures(real_episodes_file, tmp_path):
    out = tmp_path / "oracle"
    metrics = evaluate(real_episodes_file, out, EvalConfig("oracle", sim=SMALL), report_samples=2)
    assert metrics["success_rate"] == 1.0
    assert metrics["spl"] >= 0.9
    assert metrics["subgoal_success"] == [1.0, 1.0, 1.0]
    pngs = sorted(p.name for p in (out / "report").glob("*.png"))
    assert len(pngs) == 4 and any(p.endswith("_map.png") for p in pngs)
    report = (out / "report.md").read_text()
    for name in pngs:
        assert f"report/{name}" in report
    from PIL import Image

    strip = Image.open(out / "report" / [p for p in pngs if p.endswith("_frames.png")][0])
    assert strip.size[1] == 32 and strip.size[0] > 32 * 3


def test_random_agent_one_vs_two_workers(real_episodes_file, tmp_path):
    config = EvalConfig("random", seed=3, max_steps=60, sim=SMALL)
    evaluate(real_episodes_file, tmp_path / "w1", config, workers=1, report_samples=0)
    evaluate(real_episodes_file, tmp_path / "w2", config, workers=2, report_samples=0)
    assert (tmp_path / "w1" / "metrics.json").read_bytes() == (tmp_path / "w2" / "metrics.json").read_bytes()
    # Results are written in one canonical order whatever finishes first: the same bytes.
    assert (tmp_path / "w1" / "results.jsonl").read_bytes() == (tmp_path / "w2" / "results.jsonl").read_bytes()


def _eval_cmd(episodes: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "navmem.cli.main", "eval", "--agent", "random", "--episodes", str(episodes),
            "--out", str(out), "--workers", "2", "--seed", "1", "--max-steps", "150", "--size", "32",
            "--report-samples", "0"]


def test_kill_minus_nine_then_resume(real_episodes_file, tmp_path):
    ref = evaluate(real_episodes_file, tmp_path / "ref", EvalConfig("random", seed=1, max_steps=150, sim=SMALL),
                   report_samples=0)
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    proc = subprocess.Popen(_eval_cmd(real_episodes_file, out), cwd=tmp_path, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    results = out / "results.jsonl"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if results.exists() and results.read_bytes().count(b"\n") >= 2:
                break
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the whole group: the parent and its workers
        proc.wait(timeout=30)
    done_before = results.read_bytes().count(b"\n")
    assert done_before >= 2, proc.stderr.read().decode()
    assert not (out / "metrics.json").exists() or done_before == 12
    rerun = subprocess.run(_eval_cmd(real_episodes_file, out), cwd=tmp_path, env=env, capture_output=True,
                           text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    ids = [r["episode_id"] for r in lines_of(out)]
    assert len(ids) == len(set(ids)) == 12
    assert json.loads((out / "metrics.json").read_text()) == ref
    for name in ("results.jsonl", "metrics.json"):
        assert (out / name).read_bytes() == (tmp_path / "ref" / name).read_bytes()


def test_cli_errors_are_one_line(real_episodes_file, tmp_path):
    bad = tmp_path / "bad.json.gz"
    bad.write_bytes(b"\x1f\x8b\x08\x00\x00")
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    for args, message in [
        (["--agent", "random", "--episodes", str(bad)], "truncated or corrupt"),
        (["--agent", "nobody", "--episodes", str(real_episodes_file)], "unknown agent 'nobody'"),
        (["--agent", "random", "--episodes", str(tmp_path / "none.json.gz")], "episodes file not found"),
    ]:
        proc = subprocess.run([sys.executable, "-m", "navmem.cli.main", "eval", *args, "--out", str(tmp_path / "r")],
                              env=env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2
        assert proc.stderr.count("\n") == 1 and message in proc.stderr, proc.stderr
        assert not (tmp_path / "r").exists()


def test_frontier_agent_one_vs_two_workers(tmp_path):
    from real_episodes import sample_real_episodes

    from navmem.episode import save_episodes

    path = tmp_path / "few.json.gz"
    save_episodes(path, sample_real_episodes(3, 1, seed=2))
    config = EvalConfig("frontier", seed=0, max_steps=60, sim=SimConfig(width=64, height=64))
    evaluate(path, tmp_path / "w1", config, workers=1, report_samples=0)
    evaluate(path, tmp_path / "w2", config, workers=2, report_samples=0)
    assert (tmp_path / "w1" / "metrics.json").read_bytes() == (tmp_path / "w2" / "metrics.json").read_bytes()
    assert lines_of(tmp_path / "w1") != [] and sorted(map(str, lines_of(tmp_path / "w1"))) == sorted(
        map(str, lines_of(tmp_path / "w2"))
    )
