"""The visual compression tokenizer: a backbone's patch grid squeezed into a few vision tokens.

Model-agnostic: it knows a backbone's patch grid and the width and merger window of the vision tower
that reads its output, nothing about a particular VLM (`navmem.policies.astra.vision` feeds it into
Qwen2.5-VL).

Following AstraNav-Memory ("ViT-native visual compression tokenizer"): a frozen ViT gives a
patch grid (C, H0, W0); N compression blocks, each PixelUnshuffle(2) → Conv3×3 (stride 1) → BatchNorm
→ SiLU, halve both sides (spatial rate r = 4^N); a final Conv3×3 maps the channels to the width of the
vision tower's blocks (1280 for Qwen2.5-VL-3B). Rearranging (PixelUnshuffle) instead of pooling keeps
the fine geometry in the channels.

Padding rule (documented because 64× needs it): the patch grid is zero-padded at the bottom/right
to a multiple of 2^(N+1) on each side (merge size 2), so that the N halvings *and* the downstream
merger's 2×2 windows divide evenly. For a 720×640 frame at patch 16, (45, 40) becomes
    4×  (N=1): pad to ×4  → (48, 40) → (24, 20) → merger → 12×10 = 120 tokens
    16× (N=2): pad to ×8  → (48, 40) → (12, 10) → merger →  6×5  =  30 tokens
    64× (N=3): pad to ×16 → (48, 48) → ( 6,  6) → merger →  3×3  =   9 tokens
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navmem.errors import NavmemError

# The rates a tokenizer can compress by (4^N for N blocks); the one list every policy validates against.
COMPRESSION_RATES = (4, 16, 64)


def blocks_for_rate(rate: int) -> int:
    """Number of compression blocks N for a rate 4^N; NavmemError naming the valid rates otherwise."""
    if isinstance(rate, bool) or rate not in COMPRESSION_RATES:
        raise NavmemError(f"compression rate {rate!r} is not supported; expected one of {COMPRESSION_RATES}")
    return int(round(math.log(rate, 4)))


def padded_grid(grid_h: int, grid_w: int, rate: int, merge_size: int = 2) -> tuple[int, int]:
    """The backbone patch grid after padding to a multiple of 2^N · merge_size on each side."""
    mult = (2 ** blocks_for_rate(rate)) * merge_size
    return -(-grid_h // mult) * mult, -(-grid_w // mult) * mult


class CompressionBlock(nn.Module):
    """PixelUnshuffle(2) → Conv3×3 stride 1 → BatchNorm → SiLU: a quarter of the positions."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        """Map `in_channels` (before the unshuffle) to `out_channels`."""
        super().__init__()
        self.unshuffle = nn.PixelUnshuffle(2)
        self.conv = nn.Conv2d(in_channels * 4, out_channels, kernel_size=3, stride=1, padding=1, bias=False)
        self.norm = nn.BatchNorm2d(out_channels)
        self.act = nn.SiLU()

    def forward(self, x: Tensor) -> Tensor:
        """(N, C, H, W) → (N, C_out, H/2, W/2)."""
        return self.act(self.norm(self.conv(self.unshuffle(x))))


class CompressionTokenizer(nn.Module):
    """Backbone patch grid → vision-tower-width grid, compressed 4^N (rates 4, 16, 64)."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        rate: int,
        hidden_channels: int | None = None,
        merge_size: int = 2,
    ) -> None:
        """`in_channels`: backbone width (768 for DINOv3-B); `out_channels`: the vision tower's width.

        `merge_size`: side of the merger windows downstream (2 for Qwen2.5-VL); the grid is padded so
        that they divide it.
        """
        super().__init__()
        n_blocks = blocks_for_rate(rate)
        self.rate = rate
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.hidden_channels = hidden_channels or in_channels
        self.merge_size = merge_size
        widths = [in_channels] + [self.hidden_channels] * n_blocks
        self.blocks = nn.Sequential(*(CompressionBlock(a, b) for a, b in zip(widths[:-1], widths[1:])))
        self.proj = nn.Conv2d(self.hidden_channels, out_channels, kernel_size=3, stride=1, padding=1)

    def forward(self, features: Tensor) -> Tensor:
        """Backbone grid (N, C_in, H0, W0) → compressed grid (N, C_out, H, W), H and W even."""
        if features.ndim != 4 or features.shape[1] != self.in_channels:
            raise NavmemError(
                f"compressor expects features (N, {self.in_channels}, H, W), got {tuple(features.shape)}"
            )
        h0, w0 = features.shape[-2:]
        ph, pw = padded_grid(h0, w0, self.rate, self.merge_size)
        # Zero padding at bottom/right: the padded cells are "no image", the same for every frame.
        x = F.pad(features, (0, pw - w0, 0, ph - h0))
        return self.proj(self.blocks(x))


def seeded_compressor(
    in_channels: int, out_channels: int, rate: int, hidden_channels: int | None = None, seed: int = 0,
    merge_size: int = 2,
) -> CompressionTokenizer:
    """A freshly initialised tokenizer whose weights depend only on `seed`."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return CompressionTokenizer(in_channels, out_channels, rate, hidden_channels, merge_size)
