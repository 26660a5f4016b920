"""A pretrained tower named by path (`policy.backbone=DIR`): what it is, its content hash, and the refusals.

A policy that runs on a frozen tower is only reproducible with that tower's exact weights, so the
path alone is not enough: `resolve_backbone` makes the path absolute and records the sha256 of its
model.safetensors in the policy config (``backbone_sha256``) before training starts. run.json, the
config hash and every saved policy then name both, so

* a resumed run whose directory now holds another tower has another config hash and is refused by
  the training loop's config check, naming ``policy.backbone_sha256 (old -> new)``;
* a saved policy rebuilt on another tower is refused by `check_backbone`, naming both hashes.

`backbone_info` reads what a policy needs to check a directory before loading it (family, frame
size, patch, width) and refuses, in one line, a path that is not a model directory or a model of
another family. An empty ``backbone`` (the random tiny tower) and a hub id (not a local directory)
are left as they are: there is no local file to hash.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError
from navmem.jsonfile import read_json
from navmem.policies.vision.export import WEIGHTS_FILE, weights_sha256

KEY = "policy.backbone"  # how the setting is spelled on the command line, for messages


def _int_or_pair(value: Any) -> int | tuple[int, ...]:
    """An HF size field (an int, or [h, w]) as an int or a tuple."""
    if isinstance(value, (list, tuple)):
        return int(value[0]) if len(set(value)) == 1 else tuple(int(v) for v in value)
    return int(value)


def backbone_info(path: str | Path, families: Sequence[str], what: str, key: str = KEY) -> dict[str, Any]:
    """model_type, image_size, patch_size, hidden_size and sha256 of the tower at `path`.

    `families` are the model types the caller takes, `what` says in words what it takes (e.g. "the hiermem
    policy takes a SigLIP vision tower"); anything else is refused in one line naming `path`.
    """
    path = Path(path)
    expected = f"{what} ({', '.join(families)})"
    if not path.is_dir():
        raise NavmemError(f"{key} {path}: not a directory; {expected} is a model directory with config.json")
    if not (path / "config.json").is_file():
        raise NavmemError(f"{key} {path}: no config.json, so not a model directory; {expected}")
    try:
        config = read_json(path / "config.json", what="model config")
    except NavmemError as exc:
        raise NavmemError(f"{key} {path}: config.json is not JSON ({exc}); {expected}") from None
    if not isinstance(config, dict):
        raise NavmemError(f"{key} {path}: config.json is not a model config; {expected}")
    model_type = config.get("model_type")
    if model_type not in families:
        raise NavmemError(f"{key} {path}: a {model_type or 'untyped'} model, but {expected}")
    # a full SigLIP (text and vision) keeps the tower's sizes in its vision_config
    sizes = config["vision_config"] if isinstance(config.get("vision_config"), dict) else config
    missing = [k for k in ("image_size", "patch_size", "hidden_size") if k not in sizes]
    if missing:
        raise NavmemError(f"{key} {path}: config.json lacks {', '.join(missing)}; {expected}")
    if not (path / WEIGHTS_FILE).is_file():
        raise NavmemError(f"{key} {path}: no {WEIGHTS_FILE} beside config.json, so no weights to load")
    return {"model_type": model_type, "image_size": _int_or_pair(sizes["image_size"]),
            "patch_size": _int_or_pair(sizes["patch_size"]), "hidden_size": int(sizes["hidden_size"]),
            "sha256": weights_sha256(path)}


def _has_backbone_fields(config: Any) -> bool:
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        return False
    names = {f.name for f in dataclasses.fields(config)}
    return {"backbone", "backbone_sha256"} <= names


def resolve_backbone(config: Any, key: str = KEY) -> Any:
    """`config` with ``backbone`` made absolute and ``backbone_sha256`` set to its weights' sha256, when it
    names a local directory; unchanged otherwise (no such fields, "", or a hub id). A sha256 already set
    that differs from the directory's is refused, naming both."""
    if not _has_backbone_fields(config) or not config.backbone or not Path(config.backbone).is_dir():
        return config
    path = os.path.abspath(config.backbone)
    if not (Path(path) / WEIGHTS_FILE).is_file():
        raise NavmemError(f"{key} {path}: no {WEIGHTS_FILE}, so not a backbone directory")
    sha = weights_sha256(path)
    check_sha(path, config.backbone_sha256, sha, key)
    return dataclasses.replace(config, backbone=path, backbone_sha256=sha)


def check_backbone(path: str | Path, expected_sha: str, key: str = KEY) -> str:
    """The sha256 of the tower at `path`, refused (NavmemError naming both hashes) when a policy recorded
    `expected_sha` and the directory holds other weights; nothing is checked when none was recorded."""
    if not expected_sha:
        return ""
    path = Path(path)
    if not (path / WEIGHTS_FILE).is_file():
        raise NavmemError(f"{key} {path}: no {WEIGHTS_FILE} there, but the policy was trained on the tower of "
                          f"sha256 {expected_sha}")
    sha = weights_sha256(path)
    check_sha(path, expected_sha, sha, key)
    return sha


def check_sha(path: str | Path, expected: str, found: str, key: str = KEY) -> None:
    """Refuse, naming both hashes, a tower at `path` whose weights' sha256 `found` is not the `expected` one a
    policy recorded ("" records nothing): for callers that hashed the weights already (`backbone_info`)."""
    if expected and expected != found:
        raise NavmemError(f"{key} {path}: trained on tower sha256 {expected}, but {path} holds sha256 {found}; "
                          "give the tower it was trained on")
