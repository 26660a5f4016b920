"""A small discrete-action policy: a CNN over the last few frames plus a bag of instruction words.

It exists so the training loop, its CLI and its checkpoints are exercised end to end on CPU in
seconds (`navmem train toy-cpu`), with a real model on real simulator data: the batches are
`navmem.data.loaders.action.ActionCollator` batches of vlmb steps (frames of the shortest-path follower's
walk, the instruction, the follower's action) and the loss is cross-entropy over the four actions.

* frames: the last `history` frames (left-padded with zeros and masked, so a sample's features do
  not depend on the other samples of its batch), resized by the loader to `frame_size`;
  two strided convolutions, ReLU, a 4x4 average pool and a linear layer give one feature per frame;
* instruction: lower-cased words hashed (crc32, stable across processes, unlike `hash`) into
  `vocab_buckets` and averaged by an `EmbeddingBag`;
* head: an MLP over [frame features..., instruction] -> 4 logits (Action order: STOP, MOVE_FORWARD,
  TURN_LEFT, TURN_RIGHT). No batch norm: statistics over a batch would make one process's loss differ
  from N processes' at the same global batch.
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint

from navmem.errors import NavmemError
from navmem.policies.weights import load_trainable_safetensors, save_trainable_safetensors, weight_decay_groups

POLICY_NAME = "toy-action-cnn"
NUM_ACTIONS = 4
_WORD = re.compile(r"[a-z0-9]+")


@dataclass(frozen=True)
class ToyPolicyConfig:
    """Sizes of the toy policy (saved in every checkpoint's pretrained_model/config.json)."""

    frame_size: int = 32
    history: int = 2
    channels: int = 16
    hidden: int = 64
    vocab_buckets: int = 512
    text_dim: int = 32
    dropout: float = 0.0

    def __post_init__(self) -> None:
        for name in ("frame_size", "history", "channels", "hidden", "vocab_buckets", "text_dim"):
            if getattr(self, name) < 1:
                raise NavmemError(f"policy.{name} must be >= 1, got {getattr(self, name)}")
        if self.frame_size < 8:
            raise NavmemError(f"policy.frame_size must be >= 8, got {self.frame_size}")
        if not 0.0 <= self.dropout < 1.0:
            raise NavmemError(f"policy.dropout must be in [0, 1), got {self.dropout}")


def word_buckets(text: str, buckets: int) -> list[int]:
    """Bucket ids of the words of `text` (at least one: an empty text maps to bucket 0)."""
    ids = [zlib.crc32(w.encode()) % buckets for w in _WORD.findall(text.lower())]
    return ids or [0]


class ToyActionPolicy(nn.Module):
    """Frames + instruction -> action logits; meets the training loop's `TrainablePolicy` contract."""

    def __init__(self, config: ToyPolicyConfig) -> None:
        """Build the layers (random init from the global torch RNG; the loop seeds it)."""
        super().__init__()
        self.config = config
        c = config.channels
        self.trunk = nn.Sequential(
            nn.Conv2d(3, c, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(c, 2 * c, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d(4), nn.Flatten(), nn.Linear(2 * c * 16, config.hidden), nn.ReLU(),
        )
        self.text = nn.EmbeddingBag(config.vocab_buckets, config.text_dim, mode="mean")
        self.head = nn.Sequential(
            nn.Linear(config.hidden * config.history + config.text_dim, config.hidden), nn.ReLU(),
            nn.Dropout(config.dropout), nn.Linear(config.hidden, NUM_ACTIONS),
        )
        self.gradient_checkpointing = False

    # --------------------------------------------------------------------------- model
    def enable_gradient_checkpointing(self) -> None:
        """Recompute the frame trunk in the backward pass instead of keeping its activations."""
        self.gradient_checkpointing = True

    def lora_target_modules(self) -> list[str]:
        """The head's first linear layer: where `train.lora_rank > 0` puts adapters (for tests of LoRA)."""
        return ["head.0"]

    def _frames(self, frames: Tensor, mask: Tensor) -> Tensor:
        """(B, T, 3, H, W) left-padded + (B, T) mask -> (B, history * hidden)."""
        h = self.config.history
        b, t = frames.shape[:2]
        if t < h:  # pad on the left to exactly `history` frames
            frames = torch.cat([frames.new_zeros((b, h - t, *frames.shape[2:])), frames], dim=1)
            mask = torch.cat([mask.new_zeros((b, h - t)), mask], dim=1)
        frames, mask = frames[:, -h:], mask[:, -h:]
        flat = frames.reshape(b * h, *frames.shape[2:])
        if tuple(flat.shape[-2:]) != (self.config.frame_size,) * 2:
            flat = F.interpolate(flat, size=(self.config.frame_size,) * 2, mode="bilinear", align_corners=False)
        if self.gradient_checkpointing and self.training and torch.is_grad_enabled():
            feats = checkpoint(self.trunk, flat, use_reentrant=False)
        else:
            feats = self.trunk(flat)
        feats = feats.reshape(b, h, -1) * mask.unsqueeze(-1).to(feats.dtype)
        return feats.reshape(b, -1)

    def _text(self, instructions: list[str], device: torch.device) -> Tensor:
        ids, offsets = [], []
        for text in instructions:
            offsets.append(len(ids))
            ids.extend(word_buckets(text, self.config.vocab_buckets))
        return self.text(torch.tensor(ids, device=device), torch.tensor(offsets, device=device))

    def logits(self, batch: dict[str, Any]) -> Tensor:
        """(B, 4) action logits of an ActionCollator batch."""
        frames = batch["frames"]
        feats = self._frames(frames, batch["frame_mask"])
        text = self._text(list(batch["instructions"]), frames.device)
        return self.head(torch.cat([feats, text.to(feats.dtype)], dim=-1))

    def forward(self, batch: dict[str, Any]) -> Tensor:
        """The action logits (what an agent reads)."""
        return self.logits(batch)

    # --------------------------------------------------------------------------- the training contract
    def loss(self, batch: dict[str, Any]) -> Tensor:
        """Mean cross-entropy of the logits against the follower's actions."""
        return F.cross_entropy(self.logits(batch).float(), batch["actions"])

    def parameter_groups(self, lr: float) -> list[dict[str, Any]]:
        """One AdamW group of every trainable parameter; biases and the embedding without weight decay."""
        return weight_decay_groups(self, lr, lambda name, p: name.endswith("bias") or name.startswith("text."))

    def save_trainable(self, directory: Path) -> None:
        """model.safetensors in `directory`."""
        save_trainable_safetensors(self, directory)

    def load_trainable(self, directory: Path) -> None:
        """Load model.safetensors from `directory` (names and shapes must match)."""
        load_trainable_safetensors(self, directory)


# what `navmem.policies.pretrained` rebuilds a saved toy policy with
CONFIG_CLASS = ToyPolicyConfig
TRAINABLE_CLASS = ToyActionPolicy


def inference_policy(trained: ToyActionPolicy) -> ToyActionPolicy:
    """The policy an agent acts with: the trained module itself, in eval mode."""
    return trained.eval()
