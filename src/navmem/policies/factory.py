"""Policy families by name: where each one's checkpoints are written and read, imported only when asked.

Two tables. A family saved whole (`navmem.policies.<name>.checkpoint`: `save_checkpoint(policy,
directory)` and `load_checkpoint(directory) -> policy`) records `"policy": <name>` in its
config.json, so `load_checkpoint(directory)` here needs no name. A family `navmem train` trains
has a module with `CONFIG_CLASS`, `TRAINABLE_CLASS` and `inference_policy(trained)`, from which
`navmem.policies.pretrained` rebuilds a run's saved policy. Every checkpoint goes through one
entry point, `navmem.policies.loading.load_policy`. Naming a family imports nothing until it is
used, so asking for one never pays for another's dependencies.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path
from types import ModuleType
from typing import Any

from navmem.errors import NavmemError

# name → the module holding its save_checkpoint / load_checkpoint
_CHECKPOINT_MODULES: dict[str, str] = {
    "astra": "navmem.policies.astra.checkpoint",  # compressed-memory navigator on Qwen2.5-VL
    "hiermem": "navmem.policies.hiermem.checkpoint",  # Move-to-Anything's hierarchical memory
}
POLICY_NAMES: tuple[str, ...] = tuple(_CHECKPOINT_MODULES)
CONFIG_FILE = "config.json"

# name a training run records → the module with CONFIG_CLASS, TRAINABLE_CLASS and inference_policy
_TRAINED_MODULES: dict[str, str] = {
    "toy-action-cnn": "navmem.policies.toy.modeling",  # the small CNN that exercises the loop on CPU
    "astra": "navmem.policies.astra.trainable",
    "hiermem": "navmem.policies.hiermem.trainable",
    "vision": "navmem.policies.vision.modeling",  # a tower pretrained on renders, with its dense heads
}
TRAINED_POLICY_NAMES: tuple[str, ...] = tuple(_TRAINED_MODULES)


def known_policy_name(name: object) -> str:
    """`name` if it names a known policy family; NavmemError listing them otherwise."""
    if not isinstance(name, str) or name not in _CHECKPOINT_MODULES:
        raise NavmemError(f"unknown policy {name!r}; choose one of: {', '.join(POLICY_NAMES)}")
    return name


def checkpoint_module(name: str) -> ModuleType:
    """The `checkpoint` module of policy family `name`, imported now."""
    return _import(_CHECKPOINT_MODULES[known_policy_name(name)], name)


def trained_policy_module(name: str) -> ModuleType:
    """The module a saved policy of trained family `name` is rebuilt from, imported now."""
    if name not in _TRAINED_MODULES:
        raise NavmemError(f"unknown trained policy {name!r}; choose one of: {', '.join(TRAINED_POLICY_NAMES)}")
    return _import(_TRAINED_MODULES[name], name)


def _import(module: str, name: str) -> ModuleType:
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is not None and module.startswith(exc.name):
            raise NavmemError(f"policy {name!r} is not available in this installation ({module} is missing)") from None
        raise


def policy_name_of(policy: object) -> str:
    """The family a policy object belongs to: its `policy_name`, else the package its class lives in."""
    name = getattr(policy, "policy_name", None)
    if name is None:
        parts = type(policy).__module__.split(".")
        name = parts[2] if len(parts) > 2 and parts[:2] == ["navmem", "policies"] else None
    if name not in _CHECKPOINT_MODULES:
        raise NavmemError(f"{type(policy).__name__} is not a policy of a known family ({', '.join(POLICY_NAMES)})")
    return name


def save_checkpoint(policy: Any, directory: str | Path) -> Path:
    """Save `policy` with its own family's checkpoint writer; returns the directory."""
    module = checkpoint_module(policy_name_of(policy))
    module.save_checkpoint(policy, directory)
    return Path(directory)


def read_checkpoint_config(directory: str | Path) -> dict[str, Any]:
    """A checkpoint directory's config.json as a dict; NavmemError naming what is missing or broken."""
    path = Path(directory)
    if not path.is_dir():
        raise NavmemError(f"checkpoint {path}: no such directory")
    file = path / CONFIG_FILE
    if not file.is_file():
        raise NavmemError(f"checkpoint {path}: no {CONFIG_FILE} (not a navmem checkpoint, or an unfinished one)")
    try:
        meta = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, RecursionError, ValueError) as exc:
        raise NavmemError(f"{file}: not valid JSON ({exc.__class__.__name__})") from None
    if not isinstance(meta, dict):
        raise NavmemError(f"{file}: expected a JSON object, got {type(meta).__name__}")
    return meta


def recorded_policy(directory: str | Path) -> str:
    """The policy family a checkpoint directory records in its config.json."""
    name = read_checkpoint_config(directory).get("policy")
    if name not in _CHECKPOINT_MODULES:
        raise NavmemError(f"{Path(directory) / CONFIG_FILE}: policy {name!r} is not one of: {', '.join(POLICY_NAMES)}")
    return name


def load_checkpoint(directory: str | Path, policy: str | None = None) -> Any:
    """Load the checkpoint at `directory` with the family it records; with `policy`, refuse any other."""
    name = recorded_policy(directory)
    if policy is not None and name != known_policy_name(policy):
        raise NavmemError(f"checkpoint {directory} is a {name!r} policy, not {policy!r}")
    return checkpoint_module(name).load_checkpoint(directory)
