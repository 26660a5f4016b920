"""Where each frame of a history goes: short-term window, long-term groups, and their token counts.

Pure arithmetic on counts, shared by the collator (which must know how many placeholder tokens to
emit), the batch model and the streaming state (which must agree with it exactly).

A history of T frames, oldest first, the last one current:

* the last `min(T, W + 1)` frames are short-term: the current one `tokens_per_frame` tokens, each
  earlier one `history_tokens` (fewer when the config pools them further), then one newline token
  (LLaVA-OneVision's video layout);
* the `n = T - (W + 1)` older ones (if any) fill K = min(n, slots) long-term groups, contiguous and in
  order, group k holding frames [floor(k n / K), floor((k + 1) n / K)): sizes differ by at most one,
  every older frame is in exactly one group, so the slots summarise the whole past evenly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from navmem.errors import NavmemError


def tokens_per_frame(image_size: int, patch_size: int) -> int:
    """Short-term tokens of one frame: the patch grid after LLaVA-OneVision's 2×2 bilinear pooling."""
    side = image_size // patch_size
    return math.ceil(side / 2) ** 2


def pooled_side(image_size: int, patch_size: int) -> int:
    """Side of a frame's token grid after the 2×2 pooling."""
    return math.ceil((image_size // patch_size) / 2)


def group_bounds(n: int, slots: int) -> list[tuple[int, int]]:
    """Contiguous [start, end) groups of `n` older frames into at most `slots` slots (see module doc)."""
    if n < 0 or slots < 0:
        raise NavmemError(f"group_bounds needs n >= 0 and slots >= 0, got n={n}, slots={slots}")
    k = min(n, slots)
    return [(i * n // k, (i + 1) * n // k) for i in range(k)]


@dataclass(frozen=True)
class HistoryLayout:
    """How one history of `frames` frames splits, and how many placeholder tokens each part takes."""

    frames: int  # T, the current frame included
    short_frames: int  # frames in the short-term window (the last ones)
    groups: tuple[tuple[int, int], ...]  # long-term groups over the older frames [0, T - short_frames)
    tokens_per_frame: int
    slot_tokens: int
    history_tokens: int  # tokens of each short-term frame before the current one

    @property
    def short_tokens(self) -> int:
        """Tokens at `<image>`: every short-term frame's tokens, then the newline."""
        return self.tokens_per_frame + (self.short_frames - 1) * self.history_tokens + 1

    @property
    def long_tokens(self) -> int:
        """Tokens at `<history>`."""
        return len(self.groups) * self.slot_tokens

    @property
    def older_frames(self) -> int:
        """Frames before the short-term window."""
        return self.frames - self.short_frames


def history_layout(frames: int, window: int, slots: int, tokens_per_frame: int, slot_tokens: int,
                   history_tokens: int | None = None) -> HistoryLayout:
    """The layout of a `frames`-long history under window W and `slots` long-term slots (the earlier
    short-term frames `history_tokens` tokens each; None: as many as the current one)."""
    if frames < 1:
        raise NavmemError(f"a history needs at least the current frame, got {frames} frames")
    short = min(frames, window + 1)
    return HistoryLayout(
        frames=frames,
        short_frames=short,
        groups=tuple(group_bounds(frames - short, slots)),
        tokens_per_frame=tokens_per_frame,
        slot_tokens=slot_tokens,
        history_tokens=tokens_per_frame if history_tokens is None else history_tokens,
    )
