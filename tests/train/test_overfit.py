"""The loop can fit: a 32-sample batch of real vlmb steps is overfit to a loss < 0.05 within 300 steps."""

from __future__ import annotations

import dataclasses

from train_helpers import small_recipe

from navmem.train.loop import train
from navmem.train.recipe import DataBundle
from navmem.train.report import read_metrics


def test_overfit_32_samples(action_data, tmp_path):
    recipe = small_recipe({"steps": 300, "batch_size": 32, "lr": 3e-3, "warmup_steps": 10, "weight_decay": 0.0,
                           "checkpoint_every": 300, "eval_every": 0, "min_lr_ratio": 0.5})
    base_build = recipe.build_data

    def first_32(data, policy, data_dir, cache_dir):
        # The first 32 training samples, decoded once: every step then sees this one batch.
        bundle = base_build(data, policy, data_dir, cache_dir)
        items = [bundle.train[i] for i in range(32)]
        return DataBundle(train=items, collate=bundle.collate, val=None, source=bundle.source)

    recipe = dataclasses.replace(recipe, build_data=first_32, evaluate=None)
    result = train(recipe, tmp_path / "run", data_dir=action_data, progress=False)
    rows = [r for r in read_metrics(tmp_path / "run" / "metrics.jsonl") if "loss" in r]
    assert result.step == 300 and len(rows) == 300
    assert rows[0]["loss"] > 1.0  # four actions at chance: ln 4 = 1.39
    first_below = next(r["step"] for r in rows if r["loss"] < 0.05)
    assert first_below <= 300 and rows[-1]["loss"] < 0.05
