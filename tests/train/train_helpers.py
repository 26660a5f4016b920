"""Helpers shared by the training tests: test-sized toy recipes and the subprocess environment."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

# Small enough that a step is milliseconds on one shared core, large enough to learn something.
SMALL_POLICY = {"frame_size": 16, "history": 2, "channels": 8, "hidden": 32, "vocab_buckets": 128, "text_dim": 16}
SMALL_SETS = [f"policy.{k}={v}" for k, v in SMALL_POLICY.items()]
HOUSES = "0:5"  # houses 0-3 train, house 4 val_unseen


def small_recipe(train: dict | None = None, policy: dict | None = None):
    """The toy-cpu recipe at test sizes, with `train` / `policy` fields replaced."""
    from navmem.train.recipes.toy_cpu import RECIPE

    sections = RECIPE.sections()
    sections["policy"] = dataclasses.replace(sections["policy"], **{**SMALL_POLICY, **(policy or {})})
    base = {"steps": 12, "batch_size": 8, "warmup_steps": 2, "checkpoint_every": 4, "eval_every": 6,
            "eval_batches": 1, "keep_checkpoints": 2}
    sections["train"] = dataclasses.replace(sections["train"], **{**base, **(train or {})})
    return RECIPE.with_sections(sections)


def subprocess_env() -> dict:
    """The environment for `navmem` subprocesses: this tree's sources, one thread each."""
    src = str(Path(__file__).resolve().parents[2] / "src")
    return {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", ""),
            "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "TOKENIZERS_PARALLELISM": "false"}
