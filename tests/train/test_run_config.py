"""Run configs: `--set` parsing by field type, refusals by name, hashing and diffs, the schedule."""

from __future__ import annotations

import math

import pytest

from navmem.errors import NavmemError
from navmem.config import parse_assignments
from navmem.train.config import TrainConfig, apply_overrides, config_diff, config_hash, run_config
from navmem.train.loop import lr_factor
from navmem.train.recipes.toy_cpu import RECIPE


def _apply(*items: str) -> dict:
    return apply_overrides(RECIPE.sections(), parse_assignments(list(items)))


def test_overrides_parse_by_field_type():
    s = _apply("train.lr=3e-4", "train.steps=7", "train.deterministic=false", "policy.history=4",
               "data.houses=0:20", "train.precision=fp32")
    assert s["train"].lr == 3e-4 and s["train"].steps == 7 and s["train"].deterministic is False
    assert s["policy"].history == 4 and s["data"].houses == "0:20" and s["train"].precision == "fp32"
    assert s["train"].batch_size == RECIPE.train.batch_size  # untouched fields keep the recipe's values
    assert RECIPE.train.lr != 3e-4  # the recipe itself is not mutated


@pytest.mark.parametrize("item, words", [
    ("train.lrr=1", ["train.lrr", "unknown key", "train.lr"]),
    ("optim.lr=1", ["optim.lr", "unknown key"]),
    ("train.steps=ten", ["train.steps=ten", "int"]),
    ("train.steps=1.5", ["train.steps=1.5", "int"]),
    ("train.deterministic=maybe", ["train.deterministic", "bool"]),
    ("train.lr", ["expected key=value"]),
    ("train.steps=0", ["train.steps", ">= 1"]),
    ("train.precision=fp8", ["train.precision", "fp8"]),
    ("policy.dropout=1.5", ["policy.dropout"]),
])
def test_bad_overrides_are_refused_by_name(item, words):
    with pytest.raises(NavmemError) as err:
        _apply(item)
    message = str(err.value)
    assert "\n" not in message
    for w in words:
        assert w in message


def test_hash_and_diff_name_the_changed_keys():
    a = run_config(RECIPE.sections())
    b = run_config(_apply("train.lr=0.5", "policy.history=3"))
    assert config_hash(a) == config_hash(run_config(RECIPE.sections()))
    assert config_hash(a) != config_hash(b)
    assert config_diff(a, b) == [f"policy.history ({RECIPE.policy.history} -> 3)", f"train.lr ({RECIPE.train.lr} -> 0.5)"]
    assert config_diff(a, a) == []


def test_schedule_is_warmup_then_cosine():
    cfg = TrainConfig(steps=110, warmup_steps=10, min_lr_ratio=0.1)
    assert [lr_factor(s, cfg) for s in range(3)] == [0.1, 0.2, pytest.approx(0.3)]
    assert lr_factor(9, cfg) == 1.0 and lr_factor(10, cfg) == 1.0
    # halfway through the cosine: the mean of the peak and the floor
    assert lr_factor(60, cfg) == pytest.approx(0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 0.5)))
    assert lr_factor(110, cfg) == pytest.approx(0.1)
    values = [lr_factor(s, cfg) for s in range(10, 111)]
    assert all(a >= b for a, b in zip(values, values[1:]))  # never rises after warm-up


def test_epochs_and_warmup_ratio_resolve_to_steps_and_keep_old_hashes():
    from navmem.train.config import LATER_DEFAULTS, resolve_schedule

    cfg = TrainConfig(steps=7, warmup_steps=3, batch_size=4, grad_accum=2, epochs=2.0, warmup_ratio=0.05)
    done = resolve_schedule(cfg, samples=100)
    assert done.steps == math.ceil(2 * 100 / 8) == 25 and done.warmup_steps == round(0.05 * 25) == 1
    plain = TrainConfig(steps=7, warmup_steps=3)
    assert resolve_schedule(plain, samples=100) == plain  # unset: steps stay as given
    # a run written before these keys existed hashes as it did then
    config = run_config(RECIPE.sections())
    old = {**config, "train": {k: v for k, v in config["train"].items() if k not in LATER_DEFAULTS["train"]}}
    assert config_hash(old) == config_hash(config)
    assert config_hash(run_config(_apply("train.epochs=1"))) != config_hash(config)
    with pytest.raises(NavmemError, match="warmup_ratio"):
        TrainConfig(warmup_ratio=1.5)
