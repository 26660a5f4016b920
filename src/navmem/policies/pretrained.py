"""A saved policy: the directory `navmem train` writes as ``RUN/checkpoints/<step>/pretrained_model/``.

It holds what an agent needs and nothing a training run alone needs::

    config.json         {"format": "navmem-policy", "version": 1, "policy": name, "config": the family's
                         dataclass config, "seed": the seed the policy was built under, "lora": null or
                         {"rank", "alpha", "dropout"}}; written last
    model.safetensors   the trainable weights (`navmem.policies.weights`)
    train_config.json   the whole config of the run that made it (policy, data, train sections)
    tokenizer files     where the family has a tokenizer (astra: tokenizer/; hiermem: tokenizer.json ...)

Only what trained is saved: `load_pretrained` rebuilds the family's policy from its config under
the recorded seed (so parts initialised at random and kept frozen, a LoRA base layer of a model
not loaded from weights, come out as they were in the run), re-injects LoRA adapters, and loads
the weights over it. The families are found by name in `navmem.policies.factory`, imported only
when asked; nothing here imports the training code.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError
from navmem.files import atomic_write_json

FORMAT = "navmem-policy"
VERSION = 1
CONFIG_FILE = "config.json"
TRAIN_CONFIG_FILE = "train_config.json"


def save_pretrained(policy: Any, directory: str | Path, name: str, config: dict[str, Any], seed: int,
                    lora: dict[str, Any] | None = None, train_config: dict[str, Any] | None = None) -> Path:
    """Write trainable `policy` of family `name` (its dataclass `config` as JSON) as a saved policy.

    `seed` is the global seed the policy was built under; `lora` the adapters' settings when a run
    injected them; `train_config` the run's whole config. config.json goes last: with it the
    directory is complete (a step directory is sealed as a whole by the training checkpoint too).
    """
    path = Path(directory)
    path.mkdir(parents=True, exist_ok=True)
    policy.save_trainable(path)
    save_processor = getattr(policy, "save_processor", None)
    if callable(save_processor):
        save_processor(path)
    if train_config is not None:
        atomic_write_json(path / TRAIN_CONFIG_FILE, train_config)
    atomic_write_json(path / CONFIG_FILE, {"format": FORMAT, "version": VERSION, "policy": name, "config": config,
                                           "seed": int(seed), "lora": lora})
    return path


def is_pretrained(directory: str | Path) -> bool:
    """Whether `directory` is a saved policy in this format (its config.json says so)."""
    try:
        meta = json.loads((Path(directory) / CONFIG_FILE).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and meta.get("format") == FORMAT


def read_pretrained_config(directory: str | Path) -> dict[str, Any]:
    """A saved policy's config.json, checked: format, version, a known family, a config object."""
    from navmem.policies.factory import TRAINED_POLICY_NAMES

    file = Path(directory) / CONFIG_FILE
    try:
        meta = json.loads(file.read_text())
    except FileNotFoundError:
        raise NavmemError(f"{file}: missing, so {directory} is not a saved policy") from None
    except (OSError, ValueError) as exc:
        raise NavmemError(f"{file}: not a readable JSON file ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise NavmemError(f"{file}: not a navmem saved-policy config (no \"format\": \"{FORMAT}\")")
    if meta.get("version") != VERSION:
        raise NavmemError(f"{file}: saved-policy format version {meta.get('version')!r}; this navmem reads {VERSION}")
    if meta.get("policy") not in TRAINED_POLICY_NAMES:
        raise NavmemError(f"{file}: policy {meta.get('policy')!r} is not one of: {', '.join(TRAINED_POLICY_NAMES)}")
    if not isinstance(meta.get("config"), dict):
        raise NavmemError(f"{file}: \"config\" must be a JSON object")
    return meta


def load_pretrained(directory: str | Path, policy: str | None = None) -> Any:
    """The trainable policy a saved policy directory holds, with its weights (see the module doc).

    With `policy`, one of another family is refused by name; so is a config with fields the
    family's config class lacks, or weights that do not fit it.
    """
    from navmem.policies.factory import trained_policy_module

    path = Path(directory)
    meta = read_pretrained_config(path)
    name = meta["policy"]
    if policy is not None and name != policy:
        raise NavmemError(f"{path}: a saved {name!r} policy, not {policy!r}")
    family = trained_policy_module(name)
    config = _config_of(family.CONFIG_CLASS, meta["config"], path / CONFIG_FILE, name)
    from accelerate.utils import set_seed

    # The loop builds the policy right after set_seed(train.seed): parts a policy initialises at random
    # and keeps frozen (a LoRA base layer of a model not loaded from weights) come out the same here.
    set_seed(int(meta.get("seed", 0)))
    trained = family.TRAINABLE_CLASS(config)
    lora = meta.get("lora")
    if lora:
        from navmem.policies.lora import apply_lora

        apply_lora(trained, lora["rank"], lora["alpha"], lora["dropout"], name)
    trained.load_trainable(path)
    return trained


def inference_policy(trained: Any, name: str) -> Any:
    """What an agent of family `name` acts with, out of the trainable policy `load_pretrained` gave."""
    from navmem.policies.factory import trained_policy_module

    return trained_policy_module(name).inference_policy(trained)


def _config_of(config_class: type, values: dict[str, Any], source: Path, name: str) -> Any:
    """`config_class` from saved JSON values: unknown fields refused by name, lists back into tuples."""
    hints = typing.get_type_hints(config_class)
    fields = {f.name: f for f in dataclasses.fields(config_class)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise NavmemError(f"{source}: not a {name} policy config (unknown field {unknown[0]!r})")
    out = dict(values)
    for key, value in values.items():
        if typing.get_origin(hints[key]) is tuple and isinstance(value, list):
            out[key] = tuple(value)
    try:
        return config_class(**out)
    except (TypeError, ValueError) as exc:
        raise NavmemError(f"{source}: config does not fit {config_class.__name__} ({exc})") from None
