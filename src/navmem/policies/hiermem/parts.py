"""The modules the hierarchical-memory policy adds to stock LLaVA-OneVision (`navmem.policies.hiermem.modeling`).

`SlotMLP` turns a group of frames' mean feature into a long-term memory slot; `zero_embedding`
makes the temporal and segment embeddings; `SemanticHead` is the auxiliary per-token semantic
classifier, tied to the class names' word embeddings when asked (`class_name_ids`). Each starts
as a no-op on what the pretrained model already computes, so fine-tuning does not begin from noise.
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class SlotMLP(nn.Module):
    """slot = m + W2 GELU(W1 m): Move-to-Anything's "mean + MLP", starting as the identity on the mean."""

    def __init__(self, dim: int) -> None:
        """Two D×D layers; the second starts at zero."""
        super().__init__()
        self.fc1 = nn.Linear(dim, dim)
        self.fc2 = nn.Linear(dim, dim)
        nn.init.zeros_(self.fc2.weight)
        nn.init.zeros_(self.fc2.bias)

    def forward(self, mean: Tensor) -> Tensor:
        """Slots from group means, any leading shape."""
        return mean + self.fc2(F.gelu(self.fc1(mean)))


class SemanticHead(nn.Module):
    """Per-token semantic classes from visual features: a linear layer, or tied to the class names' word embeddings.

    Tied (`aux_semantic_tied`), class c's logit is s · cos(feature, mean embedding of c's name
    tokens) + b_c, so training it pulls a visual token of a bench towards the LM's own embedding of
    the word "bench": the instruction's word and the thing it names start out close, which is the
    match the policy's attention has to find.
    """

    def __init__(self, dim: int, classes: int, name_ids: Tensor | None = None) -> None:
        """`name_ids` (classes, L) token ids of the class names, right-padded with -1, when tied."""
        super().__init__()
        self.linear = nn.Linear(dim, classes) if name_ids is None else None
        if name_ids is not None:
            self.register_buffer("name_ids", name_ids.clamp(min=0), persistent=False)
            self.register_buffer("name_mask", (name_ids >= 0).float(), persistent=False)
            self.log_scale = nn.Parameter(torch.tensor(math.log(10.0)))
            self.bias = nn.Parameter(torch.zeros(classes))

    def forward(self, features: Tensor, word_embeddings: nn.Embedding) -> Tensor:
        """(..., D) features -> (..., classes) logits."""
        if self.linear is not None:
            return self.linear(features)
        names = word_embeddings(self.name_ids) * self.name_mask[..., None]
        names = names.sum(1) / self.name_mask.sum(1, keepdim=True)
        cos = F.normalize(features.float(), dim=-1) @ F.normalize(names.float(), dim=-1).T
        return self.log_scale.exp() * cos + self.bias


def class_name_ids(tokenizer: Any) -> Tensor:
    """(classes, L) token ids of " <class name>" per semantic class, right-padded with -1."""
    from navmem.sim.semantic_labels import SEMANTIC_CLASSES

    rows = [tokenizer(" " + name, add_special_tokens=False)["input_ids"] for name in SEMANTIC_CLASSES]
    out = torch.full((len(rows), max(len(r) for r in rows)), -1, dtype=torch.long)
    for i, r in enumerate(rows):
        out[i, : len(r)] = torch.tensor(r, dtype=torch.long)
    return out


def zero_embedding(rows: int, dim: int, dtype: torch.dtype) -> nn.Embedding:
    """An embedding table of zeros (at least one row): an added embedding starts by changing nothing."""
    emb = nn.Embedding(max(rows, 1), dim).to(dtype)
    nn.init.zeros_(emb.weight)
    return emb
