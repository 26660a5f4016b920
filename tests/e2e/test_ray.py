"""Ray and local workers give the same bytes; a driver killed with -9 and rerun gives them again.

One local Ray instance (2 CPUs) serves the in-process runs of this module; the command-line runs
start their own with `--ray auto`, as a user's would.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("navmem.data.pipelines.vlmb")
pytest.importorskip("navmem.agents.factory")

from navmem.data.generation import generate_dataset  # noqa: E402
from navmem.data.pipelines import resolve_pipeline  # noqa: E402
from navmem.eval.runner import EvalConfig, evaluate  # noqa: E402
from navmem.sim.base import SimConfig  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
HOUSES = [f"house_{s:05d}" for s in range(6)]


@pytest.fixture(scope="module", autouse=True)
def ray_instance():
    """One local Ray instance for the module, limited to 2 CPUs."""
    if not ray.is_initialized():
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield
    ray.shutdown()


def file_hashes(root: Path) -> dict[str, str]:
    """sha256 of every file of a dataset or run directory (the lock file aside)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name not in (".lock", "run.lock")}


@pytest.fixture(scope="module")
def local_vlmb(tmp_path_factory) -> dict[str, str]:
    """`navmem generate vlmb --houses 0:6` on local workers: the reference bytes."""
    spec = resolve_pipeline("vlmb")
    out = tmp_path_factory.mktemp("local") / "vlmb"
    generate_dataset(spec, HOUSES, spec.config_class(), out, workers=2, progress=False)
    hashes = file_hashes(out)
    assert any(k.endswith("frames.parquet") for k in hashes) and "meta/info.json" in hashes
    return hashes


def test_generate_on_ray_is_byte_identical_to_local(local_vlmb, tmp_path):
    spec = resolve_pipeline("vlmb")
    out = tmp_path / "vlmb"
    summary = generate_dataset(spec, HOUSES, spec.config_class(), out, workers=2, ray="auto", progress=False)
    assert summary.scenes_generated == 6 and summary.samples > 0
    assert file_hashes(out) == local_vlmb


def _generate_cmd(out: Path) -> list[str]:
    return [sys.executable, "-m", "navmem.cli.main", "generate", "vlmb", "--houses", "0:6", "--out", str(out),
            "--workers", "2", "--ray", "auto", "--quiet"]


def test_cli_on_ray_killed_then_rerun_is_byte_identical_to_local(local_vlmb, tmp_path):
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    proc = subprocess.Popen(_generate_cmd(out), cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None and not list((out / "data").glob("shard-*")):
        time.sleep(0.05)
    assert proc.poll() is None, f"the run ended before it could be killed: {proc.stderr.read().decode()}"
    os.kill(proc.pid, signal.SIGKILL)  # the driver only
    proc.communicate(timeout=60)
    assert not (out / "meta" / "info.json").exists()
    again = subprocess.run(_generate_cmd(out), cwd=tmp_path, env=env, capture_output=True, text=True, timeout=400)
    assert again.returncode == 0, again.stderr
    assert "resumed" in again.stdout
    assert file_hashes(out) == local_vlmb


def _real_episodes_file(tmp_path, count: int, seed: int):
    """`count` episodes sampled in one real house (tests/eval's sampler), saved under tmp_path."""
    sys.path.insert(0, str(REPO / "tests" / "eval"))
    try:
        from real_episodes import sample_real_episodes
    finally:
        sys.path.pop(0)
    from navmem.episode import save_episodes

    episodes = tmp_path / "episodes.json.gz"
    save_episodes(episodes, sample_real_episodes(count, 1, seed=seed))
    return episodes


def test_eval_on_ray_is_byte_identical_to_local(tmp_path):
    episodes = _real_episodes_file(tmp_path, 4, seed=3)
    config = EvalConfig("oracle", seed=0, max_steps=200, sim=SimConfig(width=32, height=32))
    local = evaluate(episodes, tmp_path / "local", config, workers=2, report_samples=1)
    on_ray = evaluate(episodes, tmp_path / "ray", config, workers=2, report_samples=1, ray="auto")
    assert local == on_ray and local["success_rate"] == 1.0
    a, b = file_hashes(tmp_path / "local"), file_hashes(tmp_path / "ray")
    assert "results.jsonl" in a and "metrics.json" in a
    assert a == b  # results, metrics, report and its pictures


def test_eval_cli_on_ray_killed_then_rerun_is_byte_identical_to_local(tmp_path):
    episodes = _real_episodes_file(tmp_path, 8, seed=5)
    config = EvalConfig("random", seed=1, max_steps=150, sim=SimConfig(width=32, height=32))
    evaluate(episodes, tmp_path / "local", config, workers=2, report_samples=0)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "navmem.cli.main", "eval", "--agent", "random", "--episodes", str(episodes),
           "--out", str(out), "--workers", "2", "--seed", "1", "--max-steps", "150", "--size", "32",
           "--report-samples", "0", "--ray", "auto"]
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    results = out / "results.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if results.exists() and results.read_bytes().count(b"\n") >= 2:
            break
        time.sleep(0.02)
    assert proc.poll() is None, f"the run ended before it could be killed: {proc.stderr.read().decode()}"
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    assert not (out / "metrics.json").exists()
    again = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    for name in ("results.jsonl", "metrics.json", "report.md"):
        assert (out / name).read_bytes() == (tmp_path / "local" / name).read_bytes(), name
