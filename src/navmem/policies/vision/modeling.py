"""The pretraining wrapper: a stock HF tower (`VisionBackbone`, trainable) plus the linear heads of its objective.

Batches are dicts of equal-size square frames and their labels, as the vision recipe's collator
builds them: ``frames`` (B, 3, S, S) float in [0, 1], ``category`` (B, S, S) int64 indices into the
vision pipeline's vocabulary, ``depth`` (B, S, S) float metres. The labels are reduced to the tower's
patch grid here (`patch_targets`), so the data stays at pixel resolution and any patch size trains
on it. In training mode each frame is flipped left-right with probability 1/2 (frames and labels
alike; the draw comes from torch's global RNG, which the loop seeds and checkpoints, so a resumed run
flips as an uninterrupted one does).

Only the tower is kept for later use (`navmem.policies.vision.export`); the heads exist to shape
its features and are saved with the checkpoints so that a run resumes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navmem.errors import NavmemError
from navmem.policies.backbone import VisionBackbone
from navmem.policies.vision.configuration import TOWER_NORMALISATION, VisionPretrainConfig, tower_config
from navmem.policies.weights import load_trainable_safetensors, save_trainable_safetensors, weight_decay_groups

POLICY_NAME = "vision"


def patch_targets(category: Tensor, depth: Tensor, patch: int, classes: int) -> tuple[Tensor, Tensor]:
    """Per-patch category histograms (B, P, classes) and mean depths (B, P) of (B, S, S) label maps,
    patches in the tower's row-major order."""
    b, h, w = category.shape
    gh, gw = h // patch, w // patch

    def patches(x: Tensor) -> Tensor:
        return x.reshape(b, gh, patch, gw, patch).permute(0, 1, 3, 2, 4).reshape(b, gh * gw, patch * patch)

    return _histograms(patches(category), classes), patches(depth.float()).mean(2)


def sincos_positions(side: int, dim: int) -> Tensor:
    """(side², dim) fixed 2-D sine-cosine position codes, row-major: half the channels code the row, half the
    column, each as sines and cosines of geometrically spaced frequencies (MAE's ViT positions)."""
    if dim % 4:
        raise NavmemError(f"sine-cosine positions need a width divisible by 4, got {dim}")
    quarter = dim // 4
    freq = 1.0 / (10000 ** (torch.arange(quarter, dtype=torch.float64) / quarter))
    coords = torch.arange(side, dtype=torch.float64)
    rows, cols = torch.meshgrid(coords, coords, indexing="ij")

    def code(x: Tensor) -> Tensor:
        angle = x.reshape(-1, 1) * freq
        return torch.cat([angle.sin(), angle.cos()], dim=1)

    return torch.cat([code(rows), code(cols)], dim=1).float()


def coverage(category: Tensor, classes: int) -> Tensor:
    """The share of each frame's pixels (B, classes) that each category covers."""
    return _histograms(category.reshape(category.shape[0], 1, -1), classes)[:, 0]


def _histograms(labels: Tensor, classes: int) -> Tensor:
    """(B, P, n) integer labels -> (B, P, classes) shares; one bincount, not a (B, P, n, classes) one-hot
    (which costs half of a training step at 96 px)."""
    b, p, n = labels.shape
    cell = torch.arange(b * p, device=labels.device).view(b, p, 1) * classes
    counts = torch.bincount((cell + labels.long()).reshape(-1), minlength=b * p * classes)
    return counts.view(b, p, classes).float() / n


class VisionPretrainer(nn.Module):
    """A DINOv3 or SigLIP tower and three linear heads; meets the training loop's `TrainablePolicy` contract."""

    policy_name = POLICY_NAME

    def __init__(self, config: VisionPretrainConfig) -> None:
        """Build the tower (random, seeded by ``config.init_seed``) and the heads; the tower trains."""
        super().__init__()
        config = config.resolved()  # the kind's frame size and patch where the config leaves them open
        self.config = config
        mean, std = TOWER_NORMALISATION[config.kind]
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.init_seed)
            backbone = VisionBackbone.from_config(tower_config(config), micro_batch=1 << 16, seed=config.init_seed)
            hidden = backbone.hidden_size
            self.category_head = nn.Linear(hidden, config.num_categories)
            self.depth_head = nn.Linear(hidden, 1)
            self.inview_head = nn.Linear(hidden, config.num_categories)
        if config.position_init == "sincos":
            table = backbone.model.embeddings.position_embedding.weight
            side = int(round(table.shape[0] ** 0.5))
            with torch.no_grad():
                table.copy_(sincos_positions(side, table.shape[1]).to(table.dtype))
        # the family's published statistics, also when a future transformers changes its defaults
        backbone.image_mean.copy_(torch.tensor(mean).view(1, 3, 1, 1))
        backbone.image_std.copy_(torch.tensor(std).view(1, 3, 1, 1))
        backbone.unfreeze()
        self.backbone = backbone

    # --------------------------------------------------------------------------- model
    def features(self, frames: Tensor) -> Tensor:
        """Patch features (B, P, C) of frames (B, 3, H, W) in [0, 1], patches row-major."""
        height, width = self.config.frame_size
        if tuple(frames.shape[-2:]) != (height, width):
            raise NavmemError(f"frames are {tuple(frames.shape[-2:])}; this tower trains on "
                              f"{height}x{width} (policy.image_height x policy.image_size)")
        return self.backbone(frames).flatten(2).transpose(1, 2)

    def _augment(self, batch: dict[str, Any]) -> tuple[Tensor, Tensor, Tensor]:
        frames, category, depth = batch["frames"], batch["category"], batch["depth"]
        if self.config.flip and self.training:
            flip = torch.rand(frames.shape[0]) < 0.5
            if bool(flip.any()):
                flip = flip.to(frames.device)
                frames = torch.where(flip.view(-1, 1, 1, 1), frames.flip(-1), frames)
                category = torch.where(flip.view(-1, 1, 1), category.flip(-1), category)
                depth = torch.where(flip.view(-1, 1, 1), depth.flip(-1), depth)
        return frames, category, depth

    def losses(self, batch: dict[str, Any]) -> dict[str, Tensor]:
        """The three unweighted mean losses of a batch: ``category``, ``depth``, ``inview``."""
        c = self.config
        frames, category, depth = self._augment(batch)
        feats = self.features(frames)
        hist, mean_depth = patch_targets(category, depth, c.patch_size, c.num_categories)
        log_probs = F.log_softmax(self.category_head(feats).float(), -1)
        category_loss = -(hist * log_probs).sum(-1).mean()
        # a patch that saw nothing (infinite or NaN depth) has no depth to learn; the near plane clamps
        valid = torch.isfinite(mean_depth)
        target = torch.log(torch.where(valid, mean_depth, 1.0).clamp(min=c.min_depth))
        error = (self.depth_head(feats).squeeze(-1).float() - target).abs()
        depth_loss = (error * valid).sum() / valid.sum().clamp(min=1)
        present = (coverage(category, c.num_categories) >= c.inview_threshold).float()
        inview_loss = F.binary_cross_entropy_with_logits(self.inview_head(feats.mean(1)).float(), present)
        return {"category": category_loss, "depth": depth_loss, "inview": inview_loss}

    def forward(self, batch: dict[str, Any]) -> Tensor:
        """The patch features of the batch's frames (what a probe or a policy reads)."""
        return self.features(batch["frames"])

    # --------------------------------------------------------------------------- the training contract
    def loss(self, batch: dict[str, Any]) -> Tensor:
        """The weighted sum of the three losses (weights ``policy.*_weight``)."""
        c = self.config
        parts = self.losses(batch)
        return c.category_weight * parts["category"] + c.depth_weight * parts["depth"] + c.inview_weight * parts["inview"]

    def parameter_groups(self, lr: float) -> list[dict[str, Any]]:
        """Weights decay; biases, norms, position embeddings and the CLS/register/mask tokens do not (as ViTs train)."""
        return weight_decay_groups(self, lr, _no_decay)

    def save_trainable(self, directory: Path) -> None:
        """model.safetensors in `directory`: tower and heads."""
        save_trainable_safetensors(self, directory)

    def load_trainable(self, directory: Path) -> None:
        """Load model.safetensors from `directory` (names and shapes must match)."""
        load_trainable_safetensors(self, directory)


def _no_decay(name: str, p: nn.Parameter) -> bool:
    """Biases, norms, position embeddings and the CLS/register/mask tokens (1-D or token tensors)."""
    return p.ndim < 2 or "token" in name.rsplit(".", 1)[-1] or "position_embedding" in name


# what `navmem.policies.pretrained` rebuilds a saved vision run with
CONFIG_CLASS = VisionPretrainConfig
TRAINABLE_CLASS = VisionPretrainer


def inference_policy(trained: VisionPretrainer) -> VisionPretrainer:
    """The pretrainer itself in eval mode (no agent acts with a tower alone; probes read `features`)."""
    return trained.eval()
