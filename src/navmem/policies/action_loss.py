"""The imitation loss: cross-entropy over actions with VLN-CE's inflection-weighting normalisation.

It lives with the policies because a policy computes its own loss; the weights it normalises are
written by the imitation pipeline (`navmem.data.pipelines.imitation.inflection_weights`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from navmem.errors import NavmemError


def weighted_action_loss(logits: Tensor, actions: Tensor, weights: Tensor | None = None,
                         episode_ids: Sequence[str] | None = None) -> Tensor:
    """Cross-entropy with VLN-CE's inflection-weighting normalisation.

    VLN-CE computes, per trajectory, sum_t w_t l_t / sum_t w_t, then the mean over trajectories.
    With `episode_ids` the same is done over the episodes present in the batch; without, the batch
    is one group: sum_i w_i l_i / sum_i w_i. Weights of 1 give the plain mean cross-entropy.
    """
    losses = F.cross_entropy(logits, actions, reduction="none")
    w = torch.ones_like(losses) if weights is None else weights.to(losses.dtype)
    if episode_ids is None:
        return (w * losses).sum() / w.sum()
    if len(episode_ids) != losses.shape[0]:
        raise NavmemError(f"{len(episode_ids)} episode ids for a batch of {losses.shape[0]}")
    groups: dict[str, int] = {}
    gid = torch.tensor([groups.setdefault(str(e), len(groups)) for e in episode_ids], device=losses.device)
    num = torch.zeros(len(groups), dtype=losses.dtype, device=losses.device).index_add(0, gid, w * losses)
    den = torch.zeros(len(groups), dtype=losses.dtype, device=losses.device).index_add(0, gid, w)
    return (num / den).mean()
