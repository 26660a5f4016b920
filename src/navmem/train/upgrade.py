"""`navmem train --upgrade RUN`: a run's checkpoints from the flat layout of earlier versions into today's.

Before, a step directory held everything side by side: ``trainable.safetensors``, ``policy.json``
({"policy", "config"}), ``config.json`` (the run config), ``optimizer.pt``, ``scheduler.pt``,
``rng-<rank>.json`` and the manifest ``checkpoint.json`` (version 1). Now it holds a saved policy
(``pretrained_model/``) beside the training state (``training_state/``, manifest last); see
`navmem.train.checkpoint`. The conversion copies, never edits: each old step is verified against
its manifest, rebuilt in a temporary directory and swapped in whole (`navmem.files.seal_directory`),
so a kill leaves every step old or new, and a rerun converts what is left. Nothing is retrained:
the weights, optimiser, schedule and RNG states are the same bytes, and the run resumes as before.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from navmem.errors import NavmemError
from navmem.policies.loading import (CHECKPOINTS_DIR, FLAT_MANIFEST, PRETRAINED_DIR, TRAINING_STATE_DIR,
                                     is_flat_checkpoint, verify_files)
from navmem.policies.pretrained import save_pretrained
from navmem.policies.weights import WEIGHTS_FILE
from navmem.train import checkpoint as ckpt

FLAT_VERSION = 1
FLAT_WEIGHTS = "trainable.safetensors"
FLAT_POLICY = "policy.json"
FLAT_CONFIG = "config.json"
STATE_FILES = ("optimizer.pt", "scheduler.pt")


class _CopiedWeights:
    """What `save_pretrained` asks of a policy, answered by copying the flat step's weights file."""

    def __init__(self, source: Path) -> None:
        self.source = source

    def save_trainable(self, directory: Path) -> None:
        shutil.copyfile(self.source, Path(directory) / WEIGHTS_FILE)


def upgrade_step(step_dir: Path) -> Path:
    """Convert one flat step checkpoint in place (verified first); returns its directory."""
    manifest = ckpt.read_json(step_dir / FLAT_MANIFEST)
    if not isinstance(manifest, dict) or manifest.get("version") != FLAT_VERSION:
        raise NavmemError(f"{step_dir / FLAT_MANIFEST}: not a version {FLAT_VERSION} navmem checkpoint manifest")
    verify_files(step_dir, manifest.get("files", {}))
    policy = ckpt.read_json(step_dir / FLAT_POLICY)
    config = ckpt.read_json(step_dir / FLAT_CONFIG)
    train = config.get("train", {}) if isinstance(config, dict) else {}
    rank = int(train.get("lora_rank", 0))
    lora = ({"rank": rank, "alpha": train["lora_alpha"], "dropout": train["lora_dropout"]} if rank > 0 else None)
    root = step_dir.parent
    tmp = ckpt.make_temp(root, int(step_dir.name))
    save_pretrained(_CopiedWeights(step_dir / FLAT_WEIGHTS), tmp / PRETRAINED_DIR, policy["policy"],
                    policy["config"], int(train.get("seed", 0)), lora, config)
    state = tmp / TRAINING_STATE_DIR
    for name in (*STATE_FILES, *sorted(p.name for p in step_dir.glob("rng-*.json"))):
        shutil.copyfile(step_dir / name, state / name)
    # `latest` names the step directory by name, so it keeps naming this one after the swap
    return ckpt.seal(root, tmp, {k: v for k, v in manifest.items() if k not in ("format", "version", "files")})


def upgrade_run(run: str | Path) -> list[int]:
    """Convert every flat step checkpoint of run `run`; the steps converted (none when it was up to date)."""
    root = Path(run) / CHECKPOINTS_DIR
    if not root.is_dir():
        raise NavmemError(f"--upgrade {run}: not a training run (no {CHECKPOINTS_DIR}/ directory)")
    ckpt.remove_stale(root)  # half-written checkpoints of a killed run or conversion (a step moved aside returns)
    done = []
    for step in ckpt.checkpoint_steps(root):
        step_dir = root / ckpt.step_name(step)
        if is_flat_checkpoint(step_dir):
            upgrade_step(step_dir)
            done.append(step)
    return done
