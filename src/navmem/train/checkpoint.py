"""Checkpoints: atomic, verified, resumable.

Layout of ``RUN/checkpoints/`` (the names live in `navmem.policies.loading`, which reads them too)::

    00000120/                  one checkpoint per saved step (8 digits, so `ls` sorts them)
      pretrained_model/        the saved policy, loadable without any training code
        config.json            {"format": "navmem-policy", "policy": name, "config": the policy's dataclass
                               config, "seed", "lora"} (`navmem.policies.pretrained`)
        model.safetensors      the policy's trainable weights (whatever `save_trainable` writes)
        train_config.json      the whole run config (policy, data, train sections)
        tokenizer files        where the policy has a tokenizer
      training_state/
        optimizer.pt           AdamW state (torch.save of tensors and numbers; read with weights_only)
        scheduler.pt           LR-schedule state
        rng-<rank>.json        python, numpy, torch (and CUDA) RNG states of each process
        checkpoint.json        the manifest, written last: step, data position (epoch, batch offset),
                               config hash, policy, world size, and size + sha256 of every file above
    latest -> 00000120         a symlink, replaced by rename, so it always names a complete checkpoint
    .tmp-00000130/             a checkpoint being written (deleted by the next run)

A checkpoint is written into ``.tmp-<step>`` and renamed into place, then `latest` is replaced; only
then are all but the last K removed. A kill at any moment leaves `latest` naming a complete
checkpoint (or no `latest` before the first). Reading verifies every file against the manifest,
so a truncated or corrupted checkpoint is refused by name instead of training on half a state.
"""

from __future__ import annotations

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
from navmem.policies.loading import (LATEST, MANIFEST, MANIFEST_FORMAT, MANIFEST_VERSION, PRETRAINED_DIR,
                                     TRAINING_STATE_DIR, file_digests, read_manifest)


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
    for aside in root.glob(".*.old-*"):
        # a swap (`seal`) killed between moving the old step aside and renaming the new one in:
        # the old one comes back rather than going with the stale files
        name = aside.name[1:].split(".old-")[0]
        if name.isdigit() and aside.is_dir() and not (root / name).exists():
            aside.rename(root / name)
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


@dataclass(frozen=True)
class CheckpointInfo:
    """A verified checkpoint: its directory and manifest."""

    path: Path
    manifest: dict

    @property
    def step(self) -> int:
        """The optimiser steps done when it was written."""
        return int(self.manifest["step"])

    @property
    def pretrained(self) -> Path:
        """Its saved policy directory."""
        return self.path / PRETRAINED_DIR

    @property
    def training_state(self) -> Path:
        """Its optimiser, schedule and RNG states."""
        return self.path / TRAINING_STATE_DIR


def make_temp(root: Path, step: int) -> Path:
    """A fresh, empty temporary directory of step `step` with its two parts (one process creates it)."""
    tmp = temp_dir(root, step)
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / PRETRAINED_DIR).mkdir(parents=True)
    (tmp / TRAINING_STATE_DIR).mkdir()
    return tmp


def seal(root: Path, tmp: Path, manifest: dict) -> Path:
    """Write the manifest of the checkpoint assembled in `tmp` (last), then rename it into place."""
    step = int(manifest["step"])
    record = {"format": MANIFEST_FORMAT, "version": MANIFEST_VERSION, **manifest, "files": file_digests(tmp)}
    write_json_atomic(tmp / MANIFEST, record)
    # replace=True: a directory of this step is one a run killed after this rename but before
    # `latest` moved wrote (or a flat one being upgraded); seal_directory fsyncs every file first
    final = root / step_name(step)
    seal_directory(tmp, final, replace=True)
    return final


def finish(root: Path, tmp: Path, manifest: dict, keep: int) -> Path:
    """Seal the checkpoint assembled in `tmp`, point `latest` at it, prune to `keep`."""
    final = seal(root, tmp, manifest)
    step = int(manifest["step"])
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
    """The checkpoint at `path` (a step directory or `latest`), after checking every file's size and sha256
    against its manifest; a run in the flat layout of earlier versions is refused with the upgrade command."""
    path = Path(path)
    if path.is_symlink() or path.name == LATEST:
        path = path.resolve()
    return CheckpointInfo(path, read_manifest(path))


def check_checkpoint_policy(info: CheckpointInfo, policy_name: str) -> None:
    """Refuse a checkpoint that holds another policy than `policy_name` (NavmemError naming both)."""
    found = info.manifest.get("policy")
    if found != policy_name:
        raise NavmemError(f"{info.path}: a checkpoint of policy {found!r}, not of {policy_name!r}")
