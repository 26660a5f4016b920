"""Training configuration: `TrainConfig`, the run config of a recipe, `--set key=value`, hashing and diffs.

A run's config is three dataclass sections, flattened to dotted keys for the command line:
``policy.*`` (the policy's own config), ``data.*`` (the data builder's) and ``train.*`` (`TrainConfig`:
optimiser, schedule and loop). `apply_overrides` parses ``--set`` values with `navmem.config`, the one
settings parser, so a wrong type or an unknown key is refused in the same words as everywhere.
`config_hash` hashes the canonical JSON of the whole config; a resume compares it and `config_diff`
names the keys that differ.

The time budget (``--minutes``) is not part of the config: it only decides when a run stops and
checkpoints, never what it computes, so a run resumed with another budget still trains identically.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

from navmem.config import Setting, apply_settings, check_keys, settings_of
from navmem.errors import NavmemError

PRECISIONS = ("auto", "fp32", "bf16")
SECTIONS = ("policy", "data", "train")


@dataclass(frozen=True)
class TrainConfig:
    """The optimiser (AdamW), the schedule (linear warm-up, then cosine to `min_lr_ratio`) and the loop."""

    seed: int = field(default=0, metadata={"help": "seeds the data order, the policy's init and every RNG"})
    steps: int = field(default=200, metadata={"help": "optimiser steps"})
    batch_size: int = field(default=16, metadata={"help": "samples per micro-batch, over all processes"})
    grad_accum: int = field(default=1, metadata={"help": "micro-batches per optimiser step"})
    lr: float = field(default=1e-3, metadata={"help": "peak learning rate (policies may scale it per group)"})
    weight_decay: float = 0.01
    beta1: float = 0.9
    beta2: float = 0.999
    warmup_steps: int = field(default=10, metadata={"help": "linear warm-up from lr/warmup to lr"})
    epochs: float = field(default=0.0, metadata={
        "help": "> 0: train this many passes over the data instead of `steps` (resolved once the data is built)"})
    warmup_ratio: float = field(default=0.0, metadata={"help": "> 0: warm up over this share of the steps instead"})
    min_lr_ratio: float = field(default=0.1, metadata={"help": "the cosine ends at lr * min_lr_ratio"})
    clip_norm: float = field(default=1.0, metadata={"help": "gradient-norm clipping; 0 turns it off"})
    precision: str = field(default="auto", metadata={"help": "auto (bf16 where the GPU has it), fp32 or bf16"})
    gradient_checkpointing: bool = field(default=False, metadata={"help": "asks the policy to recompute activations"})
    lora_rank: int = field(default=0, metadata={"help": "LoRA rank on the policy's LoRA targets; 0 = off"})
    lora_alpha: float = 16.0
    lora_dropout: float = 0.0
    checkpoint_every: int = field(default=50, metadata={"help": "steps between checkpoints (and one at the end)"})
    keep_checkpoints: int = field(default=3, metadata={"help": "the last K checkpoints are kept"})
    eval_every: int = field(default=50, metadata={"help": "steps between held-out losses; 0 = never"})
    eval_batches: int = field(default=4, metadata={"help": "held-out batches per held-out loss"})
    init_from: str = field(default="", metadata={
        "help": "a checkpoint (or run) whose trainable weights start a fresh run: fine-tuning; \"\" = the policy's init"})
    deterministic: bool = field(default=True, metadata={"help": "deterministic torch algorithms"})
    find_unused_parameters: bool = field(default=False, metadata={
        "help": "DDP: allow trainable parameters that a step's loss does not use (slower)"})

    def __post_init__(self) -> None:
        positive = {"steps": self.steps, "batch_size": self.batch_size, "grad_accum": self.grad_accum,
                    "checkpoint_every": self.checkpoint_every, "keep_checkpoints": self.keep_checkpoints,
                    "eval_batches": self.eval_batches}
        for name, value in positive.items():
            if value < 1:
                raise NavmemError(f"train.{name} must be >= 1, got {value}")
        if not self.lr > 0:
            raise NavmemError(f"train.lr must be > 0, got {self.lr}")
        for name in ("warmup_steps", "eval_every", "lora_rank"):
            if getattr(self, name) < 0:
                raise NavmemError(f"train.{name} must be >= 0, got {getattr(self, name)}")
        if self.clip_norm < 0 or self.weight_decay < 0 or not 0 <= self.min_lr_ratio <= 1:
            raise NavmemError(f"train.clip_norm ({self.clip_norm}) and train.weight_decay ({self.weight_decay}) "
                              f"must be >= 0 and train.min_lr_ratio ({self.min_lr_ratio}) in [0, 1]")
        if not (self.epochs >= 0 and 0 <= self.warmup_ratio < 1):
            raise NavmemError(f"train.epochs ({self.epochs}) must be >= 0 and train.warmup_ratio ({self.warmup_ratio}) "
                              "in [0, 1)")
        if self.precision not in PRECISIONS:
            raise NavmemError(f"train.precision {self.precision!r}: choose one of {', '.join(PRECISIONS)}")


# ----------------------------------------------------------------------------- flat keys
def config_to_json(config: Any) -> dict:
    """A dataclass config as plain JSON values (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def run_config(sections: dict[str, Any]) -> dict:
    """{"policy": {...}, "data": {...}, "train": {...}} from the three dataclass configs."""
    return {name: config_to_json(sections[name]) for name in SECTIONS}


def flat_keys(config: dict) -> dict[str, Any]:
    """{"train.lr": 0.001, ...} from a run config (nested dicts become dotted keys)."""
    out: dict[str, Any] = {}
    for name, section in config.items():
        for key, value in section.items():
            if isinstance(value, dict):
                for sub, v in value.items():
                    out[f"{name}.{key}.{sub}"] = v
            else:
                out[f"{name}.{key}"] = value
    return out


# Keys added after runs were written with this loop: at these values they change nothing, so they
# are left out of the hash and a run saved before them still resumes.
# Settings added after runs existed, at the values those runs had: left out of the hash at these values, so
# that an old run resumes. The loop's own; a recipe adds its sections' (`Recipe.later_defaults`).
LATER_DEFAULTS: dict[str, dict[str, Any]] = {"train": {"epochs": 0.0, "warmup_ratio": 0.0}}


def resolve_schedule(config: TrainConfig, samples: int) -> TrainConfig:
    """`config` with `epochs` and `warmup_ratio` (when set) turned into `steps` and `warmup_steps` for `samples` items."""
    import math

    steps = config.steps
    if config.epochs > 0:
        steps = max(1, math.ceil(config.epochs * samples / (config.batch_size * config.grad_accum)))
    warmup = round(config.warmup_ratio * steps) if config.warmup_ratio > 0 else config.warmup_steps
    return dataclasses.replace(config, steps=steps, warmup_steps=warmup)


def config_hash(config: dict, later_defaults: dict[str, dict[str, Any]] | None = None) -> str:
    """sha256 of the canonical JSON of a run config (sorted keys, no whitespace), settings at their
    `LATER_DEFAULTS` (and `later_defaults`, a recipe's) values left out."""
    later = {name: {**LATER_DEFAULTS.get(name, {}), **(later_defaults or {}).get(name, {})}
             for name in set(LATER_DEFAULTS) | set(later_defaults or {})}
    trimmed = {name: ({k: v for k, v in section.items() if later.get(name, {}).get(k, object()) != v}
                      if isinstance(section, dict) else section) for name, section in config.items()}
    text = json.dumps(trimmed, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def config_diff(old: dict, new: dict) -> list[str]:
    """'key (old -> new)' for every dotted key whose value differs (or exists on one side only)."""
    a, b = flat_keys(old), flat_keys(new)
    missing = object()
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key, missing), b.get(key, missing)
        if va != vb:
            show = lambda v: "<absent>" if v is missing else json.dumps(v)  # noqa: E731
            out.append(f"{key} ({show(va)} -> {show(vb)})")
    return out


# ----------------------------------------------------------------------------- --set
def settable_keys(sections: dict[str, Any]) -> dict[str, Setting]:
    """dotted key ("train.lr", "policy.base.hidden") -> its `Setting`, for every settable field of the sections."""
    return {f"{name}.{key}": setting for name in SECTIONS
            for key, setting in settings_of(type(sections[name])).items()}


def apply_overrides(sections: dict[str, Any], assignments: dict[str, str]) -> dict[str, Any]:
    """New section configs with every `key=value` applied; unknown keys and wrong types are refused
    (`navmem.config` says how, in the same words as every other `--set`)."""
    check_keys(assignments, settable_keys(sections))
    out = {}
    for name in SECTIONS:
        mine = {k.split(".", 1)[1]: v for k, v in assignments.items() if k.split(".", 1)[0] == name}
        out[name] = apply_settings(sections[name], mine, prefix=f"{name}.") if mine else sections[name]
    return out
