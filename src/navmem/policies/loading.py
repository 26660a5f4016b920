"""One loader for every saved policy: a run, a run's step checkpoint, or a bare saved policy directory.

A training run's checkpoints are laid out as lerobot's::

    RUN/checkpoints/
      00000120/
        pretrained_model/      the family's saved policy, loadable on its own (`navmem.policies.pretrained`)
        training_state/        optimiser, schedule, RNG states (`navmem.train.checkpoint`), and
          checkpoint.json      the step's manifest, written last: size + sha256 of every file above
      latest -> 00000120

`load_policy(path)` takes ``RUN``, ``RUN/checkpoints/latest``, ``RUN/checkpoints/<step>`` (each
verified against the step's manifest first, so a truncated or corrupt file is refused by name),
or a bare policy directory: a ``pretrained_model/`` copied anywhere, or a family's whole saved
policy (`navmem.policies.factory.save_checkpoint`). A run written in the flat layout of earlier
versions is refused with the command that converts it. Nothing here imports the training code.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError

CHECKPOINTS_DIR = "checkpoints"
LATEST = "latest"
PRETRAINED_DIR = "pretrained_model"
TRAINING_STATE_DIR = "training_state"
MANIFEST = f"{TRAINING_STATE_DIR}/checkpoint.json"  # relative to the step directory
MANIFEST_FORMAT = "navmem-checkpoint"
MANIFEST_VERSION = 2  # 1: the flat layout (trainable.safetensors, policy.json, checkpoint.json side by side)
FLAT_MANIFEST = "checkpoint.json"


# ----------------------------------------------------------------------------- file digests
def file_sha256(path: Path) -> str:
    """The sha256 of one file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def file_digests(directory: Path, skip: str = MANIFEST) -> dict[str, dict[str, Any]]:
    """relative path -> {bytes, sha256} of every file under `directory` but `skip` (the manifest itself)."""
    out = {}
    for path in sorted(Path(directory).rglob("*")):
        name = path.relative_to(directory).as_posix()
        if path.is_file() and name != skip:
            out[name] = {"bytes": path.stat().st_size, "sha256": file_sha256(path)}
    return out


def verify_files(directory: Path, files: dict[str, dict[str, Any]], under: str = "") -> None:
    """NavmemError naming the first file listed in `files` (those below `under`) that is missing or differs."""
    for name, expect in files.items():
        if not name.startswith(under):
            continue
        file = Path(directory) / name
        if not file.is_file():
            raise NavmemError(f"{file}: missing from the checkpoint")
        size = file.stat().st_size
        if size != expect["bytes"]:
            raise NavmemError(f"{file}: truncated or altered ({size} bytes, the manifest says {expect['bytes']})")
        if file_sha256(file) != expect["sha256"]:
            raise NavmemError(f"{file}: corrupt (its sha256 differs from the manifest's)")


# ----------------------------------------------------------------------------- the step layout
def is_flat_checkpoint(directory: Path) -> bool:
    """Whether `directory` is a step checkpoint in the flat layout of earlier versions."""
    return (directory / FLAT_MANIFEST).is_file() and not (directory / TRAINING_STATE_DIR).is_dir()


def refuse_flat(step_dir: Path) -> None:
    """NavmemError with the command that converts the run, when `step_dir` is in the flat layout."""
    if is_flat_checkpoint(step_dir):
        run = step_dir.parent.parent if step_dir.parent.name == CHECKPOINTS_DIR else step_dir
        raise NavmemError(f"{step_dir}: a checkpoint in the flat layout of earlier navmem versions; convert its run "
                          f"with `navmem train --upgrade {run}`")


def read_manifest(step_dir: str | Path, under: str = "") -> dict[str, Any]:
    """The manifest of step checkpoint `step_dir`, after checking its files (those below `under`; all by default)."""
    path = Path(step_dir)
    if path.is_symlink() or path.name == LATEST:
        path = path.resolve()
    if not path.is_dir():
        raise NavmemError(f"{path}: no such checkpoint directory")
    refuse_flat(path)
    file = path / MANIFEST
    if not file.is_file():
        raise NavmemError(f"{file}: missing, so {path} is not a complete navmem checkpoint")
    try:
        manifest = json.loads(file.read_text())
    except (OSError, ValueError) as exc:
        raise NavmemError(f"{file}: not a readable JSON file ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        raise NavmemError(f"{file}: not a navmem checkpoint manifest")
    if manifest.get("version") != MANIFEST_VERSION:
        raise NavmemError(f"{file}: checkpoint format version {manifest.get('version')!r}; "
                          f"this navmem reads version {MANIFEST_VERSION}")
    verify_files(path, manifest.get("files", {}), under)
    return manifest


def step_dir(path: str | Path) -> Path | None:
    """The step directory a checkpoint path names (RUN -> its latest, resolved; `latest` or a step resolved),
    without reading its files; None for a saved policy directory outside a run's steps."""
    p = Path(path)
    if (p / CHECKPOINTS_DIR).is_dir():
        p = p / CHECKPOINTS_DIR / LATEST
    p = p.resolve()
    return p if (p / PRETRAINED_DIR).is_dir() or (p / TRAINING_STATE_DIR).is_dir() else None


def saved_policy_dir(path: str | Path) -> Path:
    """The saved policy directory `path` names: RUN, a run's `latest` or step directory, or a bare one.

    A run or a step is checked against its manifest (the saved policy's files) first.
    """
    p = Path(path)
    if not p.exists():
        raise NavmemError(f"checkpoint {path}: no such directory")
    if (p / CHECKPOINTS_DIR).is_dir():  # a run directory
        link = p / CHECKPOINTS_DIR / LATEST
        if not link.exists():
            raise NavmemError(f"checkpoint {path}: a run without a finished checkpoint ({link} is missing)")
        p = link
    p = p.resolve()
    refuse_flat(p)
    if (p / PRETRAINED_DIR).is_dir() or (p / TRAINING_STATE_DIR).is_dir():  # a step directory
        read_manifest(p, under=f"{PRETRAINED_DIR}/")
        return p / PRETRAINED_DIR
    if not p.is_dir():
        raise NavmemError(f"checkpoint {path}: not a directory")
    return p


def check_saved_tower(path: str | Path) -> None:
    """Refuse, without building the policy, a saved policy whose recorded vision tower (``backbone`` and
    ``backbone_sha256`` in its config) is no longer the tower at that path: so an evaluation stops in
    one line before it writes anything, rather than in a worker."""
    from navmem.policies.backbone_ref import check_backbone
    from navmem.policies.pretrained import is_pretrained, read_pretrained_config

    directory = saved_policy_dir(path)
    if not is_pretrained(directory):
        return
    config = read_pretrained_config(directory)["config"]
    tower, sha = config.get("backbone"), config.get("backbone_sha256")
    if isinstance(tower, str) and isinstance(sha, str) and sha:
        if not Path(tower).is_dir():
            raise NavmemError(f"policy.backbone {tower}: no such directory, but the policy was trained on the tower "
                              f"of sha256 {sha} there")
        check_backbone(tower, sha)


def load_policy(path: str | Path, policy: str | None = None, device: str | None = None) -> Any:
    """The policy an agent acts with, from any of the forms `saved_policy_dir` accepts (eval mode).

    `policy` refuses a checkpoint of another family by name; `device` moves the policy there.
    """
    from navmem.policies.pretrained import inference_policy, is_pretrained, load_pretrained, read_pretrained_config

    directory = saved_policy_dir(path)
    if is_pretrained(directory):
        name = read_pretrained_config(directory)["policy"]
        loaded = inference_policy(load_pretrained(directory, policy), name)
    else:
        from navmem.policies.factory import load_checkpoint

        loaded = load_checkpoint(directory, policy=policy)
    return loaded.to(device) if device is not None else loaded


# one entry: an evaluation worker plays one checkpoint's episodes (see `shared_policy`)
_SHARED: dict[tuple[str, str | None], tuple[tuple[Any, ...], Any]] = {}


def _files_key(directory: Path) -> tuple[Any, ...]:
    """Every file below `directory` with its size and modification time: what a rewrite in place changes."""
    files = sorted(p for p in directory.rglob("*") if p.is_file())
    return tuple((str(p.relative_to(directory)), p.stat().st_size, p.stat().st_mtime_ns) for p in files)


def shared_policy(path: str | Path, policy: str | None = None) -> Any:
    """`load_policy(path, policy)`, built once per process while the saved policy's files are unchanged.

    Why: an evaluation builds a fresh agent for every episode (its seed derives from the episode),
    and building the navigator took ~3 s of a 100-step objectnav episode's ~8 s on CPU. At inference
    the weights are only read, so the agents one worker builds can share them; each agent keeps its
    own memory. A checkpoint rewritten in place (another size or modification time) is loaded again.
    """
    directory = saved_policy_dir(path)
    key = _files_key(directory)
    cached = _SHARED.get((str(directory), policy))
    if cached is not None and cached[0] == key:
        return cached[1]
    loaded = load_policy(directory, policy=policy)
    _SHARED.clear()
    _SHARED[(str(directory), policy)] = (key, loaded)
    return loaded

