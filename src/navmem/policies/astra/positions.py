"""M-RoPE positions of a prompt segment, numbered the way Qwen2.5-VL's `get_rope_index` numbers them.

A segment is runs of text tokens and runs of image tokens. Text advances one position per token on
all three axes; an image of merged grid (h, w) starting at p gets (t, row, col) = (p, p + i, p + j)
and what follows starts at p + max(h, w). Positions are shift-invariant: a segment numbered from
0 plus s is the segment numbered from s, which is what lets the streaming memory keep relative
positions and rebuild its cache without re-running the vision tower.
"""

from __future__ import annotations

import torch
from torch import Tensor


def image_runs(mask: Tensor) -> list[tuple[bool, int, int]]:
    """Maximal runs of equal values in a 1-D bool tensor: (value, start, end)."""
    n = int(mask.numel())
    if n == 0:
        return []
    change = torch.nonzero(mask[1:] != mask[:-1]).flatten().add(1).tolist()
    bounds = [0, *change, n]
    flags = mask[bounds[:-1]].tolist() if bounds[:-1] else []
    return [(bool(f), a, b) for f, a, b in zip(flags, bounds[:-1], bounds[1:])]


def mrope_positions(runs: list[tuple[bool, int, int]], grid: tuple[int, int], start: int,
                    device: torch.device) -> tuple[Tensor, int]:
    """(3, L) positions of a segment whose `image_runs` are `runs`, each image a merged `grid`,
    from position `start`; and the next free position."""
    length = runs[-1][2] if runs else 0
    pos = torch.empty(3, length, dtype=torch.long, device=device)
    cur = int(start)
    gh, gw = grid
    for flag, a, b in runs:
        if not flag:
            pos[:, a:b] = torch.arange(cur, cur + b - a, device=device)
            cur += b - a
        else:
            rows = torch.arange(gh, device=device).repeat_interleave(gw)
            cols = torch.arange(gw, device=device).repeat(gh)
            pos[0, a:b] = cur
            pos[1, a:b] = cur + rows
            pos[2, a:b] = cur + cols
            cur += max(gh, gw)
    return pos, cur
