"""`navmem train` as processes: kill -9 at random moments then the same command; two processes over gloo."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from train_helpers import HOUSES, SMALL_SETS, subprocess_env
from safetensors.torch import load_file

from navmem.config import parse_assignments
from navmem.train.config import apply_overrides
from navmem.train.loop import train
from navmem.train.recipes.toy_cpu import RECIPE
from navmem.train.report import read_metrics


def _recipe(sets: list[str]):
    return RECIPE.with_sections(apply_overrides(RECIPE.sections(), parse_assignments(sets)))


def _command(run, data, sets: list[str]) -> list[str]:
    return [sys.executable, "-m", "navmem.cli.main", "train", "toy-cpu", "--out", str(run), "--data", str(data),
            "--quiet", *[a for s in sets for a in ("--set", s)]]


def _last_step(run) -> int:
    rows = [r for r in read_metrics(run / "metrics.jsonl") if "loss" in r]
    return rows[-1]["step"] if rows else 0


def test_kill_9_three_times_then_resume_is_bit_equal(action_data, tmp_path):
    # dropout on: a resumed run must restore every RNG stream as well as weights, optimiser and data position
    sets = [*SMALL_SETS, "policy.dropout=0.2", "train.steps=36", "train.batch_size=8", "train.checkpoint_every=3",
            "train.eval_every=6", "train.eval_batches=1", "train.keep_checkpoints=2", "train.deterministic=true"]
    reference = tmp_path / "reference"
    train(_recipe(sets), reference, data_dir=action_data, progress=False)

    run = tmp_path / "killed"
    rng = np.random.default_rng(9)
    kills = []
    for _ in range(3):
        proc = subprocess.Popen(_command(run, action_data, sets), env=subprocess_env(),
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        start = _last_step(run)
        target = int(rng.integers(start + 1, min(start + 10, 33)))  # a step still ahead, never the last
        deadline = time.monotonic() + 120
        while _last_step(run) < target and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(float(rng.uniform(0, 0.05)))  # anywhere inside a step or a checkpoint write
        assert proc.poll() is None, f"the run ended before its kill: {proc.stderr.read().decode()[-500:]}"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        kills.append(_last_step(run))
    finish = subprocess.run(_command(run, action_data, sets), env=subprocess_env(), capture_output=True, text=True,
                            timeout=300)
    assert finish.returncode == 0, finish.stderr[-2000:]
    assert "resumed from step" in finish.stdout and "finished at step 36" in finish.stdout
    assert kills[0] < kills[1] < kills[2] < 36
    a = load_file(str(reference / "checkpoints" / "latest" / "pretrained_model" / "model.safetensors"))
    b = load_file(str(run / "checkpoints" / "latest" / "pretrained_model" / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    losses = lambda r: [(x["step"], x["loss"]) for x in read_metrics(r / "metrics.jsonl") if "loss" in x]  # noqa: E731
    assert losses(run) == losses(reference)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_over_gloo_follow_one_process(action_data, tmp_path):
    sets = [*SMALL_SETS, "train.steps=20", "train.batch_size=8", "train.checkpoint_every=10", "train.eval_every=0"]
    one = tmp_path / "one"
    train(_recipe(sets), one, data_dir=action_data, progress=False)
    two = tmp_path / "two"
    # Without --data: the main process generates the fixture's dataset (same config, so the same
    # samples) under RUN/data while the other waits, then both train on it.
    same_data = [f"data.houses={HOUSES}", "data.episodes_per_house=3", "data.render_size=32"]
    launch = [sys.executable, "-m", "accelerate.commands.launch", "--multi_gpu", "--num_processes", "2",
              "--num_machines", "1", "--mixed_precision", "no", "--dynamo_backend", "no",
              "--main_process_port", str(_free_port()), "-m", "navmem.cli.main", "train", "toy-cpu",
              "--out", str(two), "--quiet", *[a for s in sets + same_data for a in ("--set", s)]]
    result = subprocess.run(launch, env=subprocess_env(), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    run_json = json.loads((two / "run.json").read_text())
    assert run_json["world_size"] == 2 and run_json["data"] == str(two / "data")
    assert sorted(p.name for p in (two / "checkpoints" / "latest" / "training_state").glob("rng-*.json")) == ["rng-0.json", "rng-1.json"]
    a = [r["loss"] for r in read_metrics(one / "metrics.jsonl") if "loss" in r]
    b = [r["loss"] for r in read_metrics(two / "metrics.jsonl") if "loss" in r]
    assert len(a) == len(b) == 20
    for x, y in zip(a, b):
        assert y == pytest.approx(x, rel=1e-4)
    assert a[-1] < a[0]  # and it learned something on the way
