"""The hierarchical-memory policy's training-only auxiliary losses (the configuration's doc): where the goal is
in the current frame, and each current-frame token's semantic class. Each is zero-valued, with its head's
gradients defined, on a batch without labels, as DDP needs every parameter in every step."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def _zero(head: nn.Module) -> Tensor:
    return 0.0 * sum(p.sum() for p in head.parameters())


def target_loss(head: nn.Module, hidden: Tensor, batch: Mapping[str, Any]) -> Tensor:
    """Cross-entropy of the target head on the last hidden states (B, D) against ``target_bins`` (B,);
    rows labelled -1 (no target record) are ignored."""
    logits = head(hidden).float()
    bins = batch.get("target_bins")
    zero = _zero(head)
    if bins is None:
        return zero
    bins = bins.to(logits.device)
    if not bool((bins >= 0).any()):
        return zero
    return F.cross_entropy(logits, bins, ignore_index=-1) + zero


def semantic_loss(head: nn.Module, embeddings: nn.Module, features: Tensor, batch: Mapping[str, Any]) -> Tensor:
    """Cross-entropy of the semantic head (scoring against the LM's word `embeddings` when tied) on each
    sample's current-frame tokens. `features` are the batch's per-frame tokens (U, g², D) in the pooled
    grid's row-major order; ``semantic_grids`` (B, g, g) their classes; a sample with any unlabelled cell
    is left out."""
    zero = _zero(head)
    grids = batch.get("semantic_grids")
    if grids is None:
        return zero
    current = torch.stack([ix[-1] for ix in batch["frame_index"]]).to(features.device)
    logits = head(features[current], embeddings).float()  # (B, g², C)
    labels = grids.to(features.device).reshape(grids.shape[0], -1)
    keep = (labels >= 0).all(dim=1)
    if not bool(keep.any()):
        return zero
    return F.cross_entropy(logits[keep].reshape(-1, logits.shape[-1]), labels[keep].reshape(-1)) + zero
