"""Shared fixtures of the training tests: one small vlmb dataset per session and small toy recipes."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

# Small enough that a step is milliseconds on one shared core, large enough to learn something.
SMALL_POLICY = {"frame_size": 16, "history": 2, "channels": 8, "hidden": 32, "vocab_buckets": 128, "text_dim": 16}
SMALL_SETS = [f"policy.{k}={v}" for k, v in SMALL_POLICY.items()]
HOUSES = "0:5"  # houses 0-3 train, house 4 val_unseen


@pytest.fixture(scope="session")
def action_data(tmp_path_factory) -> Path:
    """A finished vlmb dataset (action samples of train and val_unseen houses) at small renders."""
    from navmem.train.recipes.toy_cpu import ToyDataConfig, generated_dataset

    root = tmp_path_factory.mktemp("train-data") / "vlmb"
    return generated_dataset(ToyDataConfig(houses=HOUSES, episodes_per_house=3, render_size=32), root)


def small_recipe(train: dict | None = None, policy: dict | None = None):
    """The toy-cpu recipe at test sizes, with `train` / `policy` fields replaced."""
    from navmem.train.recipes.toy_cpu import RECIPE

    sections = RECIPE.sections()
    sections["policy"] = dataclasses.replace(sections["policy"], **{**SMALL_POLICY, **(policy or {})})
    base = {"steps": 12, "batch_size": 8, "warmup_steps": 2, "checkpoint_every": 4, "eval_every": 6,
            "eval_batches": 1, "keep_checkpoints": 2}
    sections["train"] = dataclasses.replace(sections["train"], **{**base, **(train or {})})
    return RECIPE.with_sections(sections)


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread: on two shared cores a second thread makes these tiny models ~10x slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def subprocess_env() -> dict:
    """The environment for `navmem` subprocesses: this tree's sources, one thread each."""
    import os

    src = str(Path(__file__).resolve().parents[2] / "src")
    return {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", ""),
            "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "TOKENIZERS_PARALLELISM": "false"}
