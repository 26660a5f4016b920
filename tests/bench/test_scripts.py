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


def test_gpu_script_dry_run_passes_on_cpu() -> None:
    lines = [json.loads(ln) for ln in _run("benchmarks/gpu_memory.py", "--dry-run") if ln.startswith("{")]
    kinds = {ln.get("kind") for ln in lines}
    assert "train_step" in kinds and lines[-1]["kind"] == "summary"
    assert all(ln["loss"] > 0 for ln in lines if ln.get("kind") == "train_step")


def test_cpu_training_step_table() -> None:
    out = _run("benchmarks/astra_train_cpu.py", "--rates", "64", "--frames", "3", "--repeats", "1")
    row = json.loads(out[0])
    assert (row["rate"], row["frames"], row["tokens_per_frame"], row["frame_hw"]) == (64, 3, 4, [400, 352])
    assert row["s_per_iter"] > 0 and row["peak_mem_mb"] >= 0
    assert out[-1].startswith("| 64x | 3 | 4 |")
