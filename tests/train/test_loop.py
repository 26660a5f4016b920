"""The loop through its Python API: resume (bit-exact), refusals, NaN stop, accumulation, LoRA, checkpointing."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from train_helpers import small_recipe
from safetensors.torch import load_file

from navmem.errors import NavmemError
from navmem.policies.loading import load_policy
from navmem.train import checkpoint as ckpt
from navmem.train.loop import train
from navmem.train.report import read_metrics
from navmem.policies.toy.modeling import POLICY_NAME, ToyActionPolicy


def _weights(run):
    return load_file(str(run / "checkpoints" / "latest" / "pretrained_model" / "model.safetensors"))


def _losses(run):
    return [r["loss"] for r in read_metrics(run / "metrics.jsonl") if "loss" in r]


def _tree(path):
    return {str(p.relative_to(path)): (p.stat().st_size, p.stat().st_mtime_ns) for p in path.rglob("*") if p.is_file()}


def test_budget_stop_and_resume_is_bit_equal(action_data, tmp_path):
    # dropout on, so the resumed run must restore the RNG streams too, not only weights and optimiser
    recipe = small_recipe({"steps": 10}, {"dropout": 0.3})
    whole = train(recipe, tmp_path / "whole", data_dir=action_data, progress=False)
    parts = tmp_path / "parts"
    first = train(recipe, parts, data_dir=action_data, minutes=1e-9, progress=False)
    assert first.stopped == "time budget" and first.step == 1
    assert ckpt.latest(parts / "checkpoints").name == "00000001"
    second = train(recipe, parts, data_dir=action_data, minutes=1e-9, progress=False)
    assert (second.resumed_from, second.step) == (1, 2)
    rest = train(recipe, parts, data_dir=action_data, progress=False)
    assert rest.stopped == "finished" and rest.step == 10 and rest.resumed_from == 2
    a, b = _weights(tmp_path / "whole"), _weights(parts)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert _losses(tmp_path / "whole") == _losses(parts)  # each step logged once, with the same loss
    assert whole.evaluation == rest.evaluation
    assert ckpt.checkpoint_steps(parts / "checkpoints") == [8, 10]  # the last K=2 kept
    again = train(recipe, parts, data_dir=action_data, progress=False)
    assert again.stopped == "already finished" and again.step == 10


def test_changed_config_resume_is_refused_by_name(action_data, tmp_path):
    run = tmp_path / "run"
    train(small_recipe({"steps": 4}), run, data_dir=action_data, progress=False)
    before = _tree(run)
    with pytest.raises(NavmemError) as err:
        train(small_recipe({"steps": 4, "lr": 0.5}, {"history": 3}), run, data_dir=action_data, progress=False)
    message = str(err.value)
    assert "policy.history (2 -> 3)" in message and "train.lr (0.003 -> 0.5)" in message and "\n" not in message
    assert _tree(run) == before


def test_checkpoint_of_another_policy_is_refused(action_data, tmp_path):
    run = tmp_path / "run"
    train(small_recipe({"steps": 4}), run, data_dir=action_data, progress=False)
    other = dataclasses.replace(small_recipe({"steps": 4}), policy_name="other-policy")
    with pytest.raises(NavmemError, match=f"a checkpoint of policy '{POLICY_NAME}', not of 'other-policy'"):
        train(other, run, data_dir=action_data, progress=False)


@pytest.mark.parametrize("victim", ["pretrained_model/model.safetensors", "training_state/optimizer.pt",
                                    "training_state/rng-0.json"])
def test_corrupt_or_truncated_checkpoint_is_refused(action_data, tmp_path, victim):
    run = tmp_path / "run"
    train(small_recipe({"steps": 4}), run, data_dir=action_data, progress=False)
    path = run / "checkpoints" / "latest" / victim
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    before = _tree(run)
    with pytest.raises(NavmemError, match=f"{victim}: truncated"):
        train(small_recipe({"steps": 8}), run, data_dir=action_data, progress=False)  # refused before the config check
    assert _tree(run) == before


class _NanAfter(ToyActionPolicy):
    """The toy policy whose training loss turns NaN at its `bad`-th training call."""

    bad = 6

    def __init__(self, config):
        super().__init__(config)
        self.calls = 0

    def loss(self, batch):
        value = super().loss(batch)
        if self.training:
            self.calls += 1
            if self.calls >= self.bad:
                return value * float("nan")
        return value


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(action_data, tmp_path):
    recipe = dataclasses.replace(small_recipe({"steps": 10, "checkpoint_every": 2, "eval_every": 0}),
                                 build_policy=_NanAfter)
    run = tmp_path / "run"
    with pytest.raises(NavmemError) as err:
        train(recipe, run, data_dir=action_data, progress=False)
    message = str(err.value)
    assert message.startswith("step 6: the training loss is nan") and "00000004" in message
    assert ckpt.latest(run / "checkpoints").name == "00000004"
    assert ckpt.read_checkpoint(run / "checkpoints" / "latest").manifest["loss"] < 2.0
    assert not list((run / "checkpoints").glob(".*"))


def test_gradient_accumulation_matches_the_larger_batch(action_data, tmp_path):
    # Batches are consecutive slices of one permutation, so 2 x 8 samples are the same 16 samples.
    big = train(small_recipe({"steps": 6, "batch_size": 16}), tmp_path / "big", data_dir=action_data, progress=False)
    acc = train(small_recipe({"steps": 6, "batch_size": 8, "grad_accum": 2}), tmp_path / "acc", data_dir=action_data,
                progress=False)
    assert big.step == acc.step == 6
    for x, y in zip(_losses(tmp_path / "big"), _losses(tmp_path / "acc"), strict=True):
        assert y == pytest.approx(x, rel=1e-5)


def test_gradient_checkpointing_gives_the_same_training(action_data, tmp_path):
    plain = tmp_path / "plain"
    train(small_recipe({"steps": 5}), plain, data_dir=action_data, progress=False)
    train(small_recipe({"steps": 5, "gradient_checkpointing": True}), tmp_path / "gc", data_dir=action_data,
          progress=False)
    assert _losses(tmp_path / "gc") == pytest.approx(_losses(plain), rel=1e-6)


def test_lora_trains_adapters_beside_the_rest_and_reloads(action_data, tmp_path):
    run = tmp_path / "run"
    recipe = small_recipe({"steps": 5, "lora_rank": 2, "lr": 1e-2})
    train(recipe, run, data_dir=action_data, progress=False)
    saved = _weights(run)
    assert any("lora_A" in k for k in saved) and any("lora_B" in k for k in saved)
    assert not any("base_layer" in k for k in saved)  # the wrapped layer's base stays frozen
    assert any(k.startswith("trunk.") for k in saved)  # the policy's other parts keep training
    policy = load_policy(run, POLICY_NAME)
    reloaded = {n: p for n, p in policy.named_parameters() if p.requires_grad}
    assert reloaded.keys() == saved.keys() and all(torch.equal(reloaded[k], saved[k]) for k in saved)
    # the frozen base comes out of the seeded build, as in the run: the B matrices moved off zero
    assert any(float(saved[k].abs().max()) > 0 for k in saved if "lora_B" in k)


def test_resume_on_other_data_is_refused(action_data, tmp_path):
    from navmem.train.recipes.toy_cpu import ToyDataConfig, generated_dataset

    run = tmp_path / "run"
    train(small_recipe({"steps": 2, "eval_every": 0}), run, data_dir=action_data, progress=False)
    other = generated_dataset(ToyDataConfig(houses="0:2", episodes_per_house=2, render_size=32), tmp_path / "other")
    with pytest.raises(NavmemError, match="was trained on other data"):
        train(small_recipe({"steps": 2, "eval_every": 0}), run, data_dir=other, progress=False)
    # the same dataset copied elsewhere is the same data: the run resumes from it
    import shutil

    copy = shutil.copytree(action_data, tmp_path / "copy")
    train(small_recipe({"steps": 2, "eval_every": 0}), run, data_dir=copy, progress=False)


def test_bf16_autocast_trains_close_to_fp32(action_data, tmp_path):
    # On CPU bf16 is only taken when asked for (precision=auto picks it on GPUs that have it).
    train(small_recipe({"steps": 3, "eval_every": 0, "precision": "fp32"}), tmp_path / "fp32", data_dir=action_data,
          progress=False)
    train(small_recipe({"steps": 3, "eval_every": 0, "precision": "bf16"}), tmp_path / "bf16", data_dir=action_data,
          progress=False)
    full, half = _losses(tmp_path / "fp32"), _losses(tmp_path / "bf16")
    assert half == pytest.approx(full, rel=2e-2)
    assert half != full  # the matmuls and convolutions really ran in bf16


def test_epochs_set_the_number_of_steps_from_the_data(action_data, tmp_path):
    import math

    recipe = small_recipe({"epochs": 2.0, "warmup_ratio": 0.25, "steps": 1})
    bundle = recipe.build_data(recipe.data, recipe.policy, action_data, tmp_path / "cache")
    result = train(recipe, tmp_path / "run", data_dir=action_data, progress=False)
    assert result.step == math.ceil(2 * len(bundle.train) / 8) > 1
