"""Checkpoints: atomic, verified, resumable.

Layout of ``RUN/checkpoints/``::

    00000120/                  one checkpoint per saved step (8 digits, so `ls` sorts them)
      trainable.safetensors    the policy's trainable weights (whatever `save_trainable` writes)
      policy.json              {"policy": name, "config": the policy's dataclass config}
      config.json              the whole run config (policy, data, train sections)
      optimizer.pt             AdamW state (torch.save of tensors and numbers; read with weights_only)
      scheduler.pt             LR-schedule state
      rng-<rank>.json          python, numpy, torch (and CUDA) RNG states of each process
      checkpoint.json          the manifest, written last: step, data position (epoch, batch offset),
                               config hash, policy, world size, and size + sha256 of every file above
    latest -> 00000120         a symlink, replaced by rename, so it always names a complete checkpoint
    .tmp-00000130/             a checkpoint being written (deleted by the next run)

A checkpoint is written into ``.tmp-<step>`` and renamed into place, then `latest` is replaced; only
then are all but the last K removed. A kill at any moment leaves `latest` naming a complete
checkpoint (or no `latest` before the first). Reading verifies every file against the manifest,
so a truncated or corrupted checkpoint is refused by name instead of training on half a state.
"""

from __future__ import annotations

import hashlib
import json
import random
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from navmem.errors import NavmemError
from navmem.files import atomic_symlink, atomic_target, atomic_write_bytes, seal_directory

FORMAT = "navmem-checkpoint"
VERSION = 1
MANIFEST = "checkpoint.json"
LATEST = "latest"


# ----------------------------------------------------------------------------- small atomic writes
def write_json_atomic(path: Path, payload: Any) -> None:
    """JSON (sorted keys, indented), written atomically by navmem.files.

    Not `atomic_write_json`: a diverged run's NaN loss is recorded in its manifest rather than
    refused, so the checkpoint that shows the divergence can still be sealed and inspected.
    """
    atomic_write_bytes(path, (json.dumps(payload, indent=2, sort_keys=True) + "\n").encode())


def read_json(path: Path) -> Any:
    """Parsed JSON; NavmemError naming the file when it is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise NavmemError(f"{path}: file not found") from None
    except (OSError, ValueError) as exc:
        raise NavmemError(f"{path}: not a readable JSON file ({exc})") from None


def torch_save_atomic(path: Path, obj: Any) -> None:
    """torch.save through a unique temporary name, fsync, rename (navmem.files.atomic_target)."""
    with atomic_target(path) as tmp:
        torch.save(obj, tmp)


def torch_load_safe(path: Path) -> Any:
    """torch.load with weights_only (no pickle of arbitrary objects); NavmemError naming the file."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise NavmemError(f"{path}: file not found") from None
    except Exception as exc:  # torch raises RuntimeError, UnpicklingError, EOFError... on damaged files
        raise NavmemError(f"{path}: not a readable torch state file ({type(exc).__name__}: {exc})") from None


# ----------------------------------------------------------------------------- RNG states
def rng_state() -> dict[str, Any]:
    """Every global RNG state of this process, as JSON values."""
    version, internal, gauss = random.getstate()
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "python": [version, list(internal), gauss],
        "numpy": {"kind": kind, "keys": [int(k) for k in keys], "pos": int(pos), "has_gauss": int(has_gauss),
                  "cached_gaussian": float(cached)},
        "torch": torch.get_rng_state().tolist(),
    }
    if torch.cuda.is_available():
        state["cuda"] = [s.tolist() for s in torch.cuda.get_rng_state_all()]
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what `rng_state` returned."""
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    n = state["numpy"]
    np.random.set_state((n["kind"], np.asarray(n["keys"], dtype=np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    torch.set_rng_state(torch.tensor(state["torch"], dtype=torch.uint8))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([torch.tensor(s, dtype=torch.uint8) for s in state["cuda"]])


# ----------------------------------------------------------------------------- layout
def step_name(step: int) -> str:
    """The directory name of step `step`'s checkpoint."""
    return f"{int(step):08d}"


def checkpoint_steps(root: Path) -> list[int]:
    """Steps of the finished checkpoint directories under `root`, ascending."""
    if not root.is_dir():
        return []
    return sorted(int(p.name) for p in root.iterdir() if p.is_dir() and p.name.isdigit() and not p.is_symlink())


def remove_stale(root: Path) -> list[Path]:
    """Delete half-written checkpoints and temporary links a killed run left behind."""
    if not root.is_dir():
        return []
    stale = sorted(p for p in root.iterdir() if p.name.startswith("."))
    for path in stale:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    return stale


def temp_dir(root: Path, step: int) -> Path:
    """Where step `step`'s checkpoint is assembled (the same name on every process)."""
    return root / f".tmp-{step_name(step)}"


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _files_of(directory: Path) -> dict[str, dict[str, Any]]:
    out = {}
    for path in sorted(directory.rglob("*")):
        if path.is_file() and path.name != MANIFEST:
            out[str(path.relative_to(directory))] = {"bytes": path.stat().st_size, "sha256": _digest(path)}
    return out


@dataclass(frozen=True)
class CheckpointInfo:
    """A verified checkpoint: its directory and manifest."""

    path: Path
    manifest: dict

    @property
    def step(self) -> int:
        """The optimiser steps done when it was written."""
        return int(self.manifest["step"])


def finish(root: Path, tmp: Path, manifest: dict, keep: int) -> Path:
    """Seal the checkpoint assembled in `tmp`: manifest last, rename, point `latest` at it, prune to `keep`."""
    step = int(manifest["step"])
    record = {"format": FORMAT, "version": VERSION, **manifest, "files": _files_of(tmp)}
    write_json_atomic(tmp / MANIFEST, record)
    # replace=True: a directory of this step is one a run killed after this rename but before
    # `latest` moved wrote; seal_directory fsyncs every file before the rename publishes them
    final = root / step_name(step)
    seal_directory(tmp, final, replace=True)
    atomic_symlink(root / LATEST, step_name(step))
    for old in checkpoint_steps(root)[:-keep]:
        if old != step:
            shutil.rmtree(root / step_name(old), ignore_errors=True)
    return final


def latest(root: Path) -> Path | None:
    """The directory `latest` names, or None when no checkpoint was sealed yet."""
    link = root / LATEST
    if not link.is_symlink() and not link.exists():
        return None
    target = link.resolve()
    if not target.is_dir():
        raise NavmemError(f"{link}: names {target.name}, which is missing: the checkpoints were modified")
    return target


def read_checkpoint(path: Path) -> CheckpointInfo:
    """The manifest of the checkpoint at `path`, after checking every file's size and sha256."""
    path = Path(path)
    if path.is_symlink() or path.name == LATEST:
        path = path.resolve()
    if not path.is_dir():
        raise NavmemError(f"{path}: no such checkpoint directory")
    manifest_path = path / MANIFEST
    if not manifest_path.is_file():
        raise NavmemError(f"{manifest_path}: missing, so {path} is not a complete navmem checkpoint")
    manifest = read_json(manifest_path)
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise NavmemError(f"{manifest_path}: not a navmem checkpoint manifest")
    if manifest.get("version") != VERSION:
        raise NavmemError(f"{manifest_path}: checkpoint format version {manifest.get('version')!r}; "
                          f"this navmem reads version {VERSION}")
    for name, expect in manifest.get("files", {}).items():
        file = path / name
        if not file.is_file():
            raise NavmemError(f"{file}: missing from the checkpoint")
        size = file.stat().st_size
        if size != expect["bytes"]:
            raise NavmemError(f"{file}: truncated or altered ({size} bytes, the manifest says {expect['bytes']})")
        if _digest(file) != expect["sha256"]:
            raise NavmemError(f"{file}: corrupt (its sha256 differs from the manifest's)")
    return CheckpointInfo(path, manifest)


def check_checkpoint_policy(info: CheckpointInfo, policy_name: str) -> None:
    """Refuse a checkpoint that holds another policy than `policy_name` (NavmemError naming both)."""
    found = info.manifest.get("policy")
    if found != policy_name:
        raise NavmemError(f"{info.path}: a checkpoint of policy {found!r}, not of {policy_name!r}")


def is_train_checkpoint(directory: str | Path) -> bool:
    """Whether `directory` is a `navmem train` checkpoint (it has the loop's manifest)."""
    return (Path(directory) / MANIFEST).is_file()


def load_trained_policy(directory: str | Path, policy_name: str, build_policy: Any, config_class: type) -> Any:
    """`load_policy`, refusing first by name a checkpoint whose saved config has fields `config_class` lacks
    (a checkpoint of another policy family), so an agent says what it was given instead of a TypeError."""
    import dataclasses

    path = Path(directory)
    known = {f.name for f in dataclasses.fields(config_class)}
    try:
        saved = json.loads((path / "policy.json").read_text()).get("config", {})
    except (OSError, ValueError, AttributeError):
        saved = None
    if isinstance(saved, dict) and set(saved) - known:
        raise NavmemError(f"{path / 'policy.json'}: not a {policy_name} policy config (unknown field "
                          f"{sorted(set(saved) - known)[0]!r})")
    return load_policy(path, policy_name, build_policy, config_class)


def load_policy(path: Path, policy_name: str, build_policy: Any, config_class: type) -> Any:
    """Build the policy a checkpoint holds (its saved config) and load its trainable weights.

    For agents and evaluation: ``load_policy(ckpt, "toy-action-cnn", ToyActionPolicy, ToyPolicyConfig)``.
    A LoRA run's adapters are re-injected from the saved train config before loading.
    """
    info = read_checkpoint(path)
    check_checkpoint_policy(info, policy_name)
    saved = read_json(info.path / "policy.json")
    try:
        config = config_class(**_tuples(config_class, saved["config"]))
    except (TypeError, KeyError, ValueError) as exc:
        raise NavmemError(f"{info.path / 'policy.json'}: config does not fit {config_class.__name__} ({exc})") from None
    train = read_json(info.path / "config.json").get("train", {})
    from accelerate.utils import set_seed

    # The loop builds the policy right after set_seed(train.seed): parts a policy initialises at random
    # and keeps frozen (a LoRA base layer of a model not loaded from weights) come out the same here.
    set_seed(int(train.get("seed", 0)))
    policy = build_policy(config)
    if int(train.get("lora_rank", 0)) > 0:
        from navmem.train.policy import apply_lora

        apply_lora(policy, train["lora_rank"], train["lora_alpha"], train["lora_dropout"], policy_name)
    policy.load_trainable(info.path)
    return policy


def _tuples(config_class: type, values: dict) -> dict:
    """JSON lists back into the tuples a dataclass config declares."""
    import dataclasses
    import typing

    hints = typing.get_type_hints(config_class)
    out = dict(values)
    for f in dataclasses.fields(config_class):
        if f.name in out and typing.get_origin(hints[f.name]) is tuple and isinstance(out[f.name], list):
            out[f.name] = tuple(out[f.name])
    return out
