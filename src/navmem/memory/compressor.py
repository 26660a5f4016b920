"""The visual compression tokenizer: a backbone's patch grid squeezed into a few Qwen vision tokens.

Following the seed (AstraNav-Memory, "ViT-native visual compression tokenizer"): a frozen ViT gives a
patch grid (C, H0, W0); N compression blocks, each PixelUnshuffle(2) → Conv3×3 (stride 1) → BatchNorm
→ SiLU, halve both sides (spatial rate r = 4^N); a final Conv3×3 maps the channels to the width of
Qwen2.5-VL's vision blocks (1280 for the 3B model). The resulting grid enters Qwen's *first vision
block* in place of its patch embedding, and Qwen's stock 2×2 patch merger then divides the count by 4.
Rearranging (PixelUnshuffle) instead of pooling keeps the fine geometry in the channels.

Padding rule (documented because 64× needs it): the patch grid is zero-padded at the bottom/right
to a multiple of 2^(N+1) on each side, so that the N halvings *and* the merger's 2×2 windows divide
evenly. For a 720×640 frame at patch 16, (45, 40) becomes
    4×  (N=1): pad to ×4  → (48, 40) → (24, 20) → merger → 12×10 = 120 tokens
    16× (N=2): pad to ×8  → (48, 40) → (12, 10) → merger →  6×5  =  30 tokens
    64× (N=3): pad to ×16 → (48, 48) → ( 6,  6) → merger →  3×3  =   9 tokens
Rate 1× is no compressor at all: Qwen's own patch embedding on raw pixels, resized by Qwen's image
processor rules (`qwen_resized_size`: sides rounded to multiples of 28 within a pixel budget); a
720×640 frame becomes 728×644 → a 52×46 patch grid → 598 tokens.

Token order: Qwen's vision tower expects its patches grouped by merger window — for each 2×2 window
in raster order of windows, its four patches in raster order (see `Qwen2VLImageProcessor.patchify`).
`merge_order` produces exactly that sequence from a (N, C, H, W) grid; `raster_order` inverts it;
`run_vision_tower` sends such tokens through Qwen's stock vision blocks and merger.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navmem.errors import NavmemError

RATES = (1, 4, 16, 64)
# Qwen2.5-VL image-processor defaults (preprocessor_config.json of Qwen/Qwen2.5-VL-3B-Instruct).
QWEN_PATCH = 14
QWEN_MERGE = 2
QWEN_MIN_PIXELS = 56 * 56
QWEN_MAX_PIXELS = 28 * 28 * 1280


def blocks_for_rate(rate: int) -> int:
    """Number of compression blocks N for a rate 4^N; 0 for rate 1; NavmemError otherwise."""
    if rate not in RATES:
        raise NavmemError(f"compression rate {rate!r} is not supported; expected one of {RATES}")
    return int(round(math.log(rate, 4)))


def qwen_resized_size(
    height: int,
    width: int,
    factor: int = QWEN_PATCH * QWEN_MERGE,
    min_pixels: int = QWEN_MIN_PIXELS,
    max_pixels: int = QWEN_MAX_PIXELS,
) -> tuple[int, int]:
    """The (height, width) Qwen's image processor resizes a frame to (its `smart_resize` rules).

    Both sides become multiples of `factor` (nearest), then the area is brought into
    [min_pixels, max_pixels] keeping the aspect ratio.
    """
    if height < 1 or width < 1:
        raise NavmemError(f"frame size {height}x{width} must be positive")
    if max(height, width) / min(height, width) > 200:
        raise NavmemError(f"frame {height}x{width}: aspect ratio above 200 is not supported by Qwen")
    h = round(height / factor) * factor
    w = round(width / factor) * factor
    if h * w > max_pixels:
        beta = math.sqrt(height * width / max_pixels)
        h = max(factor, math.floor(height / beta / factor) * factor)
        w = max(factor, math.floor(width / beta / factor) * factor)
    elif h * w < min_pixels:
        beta = math.sqrt(min_pixels / (height * width))
        h = math.ceil(height * beta / factor) * factor
        w = math.ceil(width * beta / factor) * factor
    return h, w


def padded_grid(grid_h: int, grid_w: int, rate: int, merge_size: int = QWEN_MERGE) -> tuple[int, int]:
    """The backbone patch grid after padding to a multiple of 2^N · merge_size on each side."""
    mult = (2 ** blocks_for_rate(rate)) * merge_size
    return -(-grid_h // mult) * mult, -(-grid_w // mult) * mult


def vision_grid(
    height: int,
    width: int,
    rate: int,
    patch_size: int = 16,
    merge_size: int = QWEN_MERGE,
    qwen_patch_size: int = QWEN_PATCH,
    min_pixels: int = QWEN_MIN_PIXELS,
    max_pixels: int = QWEN_MAX_PIXELS,
) -> tuple[int, int]:
    """The grid (H, W) of tokens that enters Qwen's first vision block (before the 2×2 merger)."""
    if rate == 1:
        h, w = qwen_resized_size(height, width, qwen_patch_size * merge_size, min_pixels, max_pixels)
        return h // qwen_patch_size, w // qwen_patch_size
    gh, gw = height // patch_size, width // patch_size
    if gh < 1 or gw < 1:
        raise NavmemError(f"frame {height}x{width} is smaller than one backbone patch ({patch_size} px)")
    ph, pw = padded_grid(gh, gw, rate, merge_size)
    n = 2 ** blocks_for_rate(rate)
    return ph // n, pw // n


def tokens_per_frame(
    height: int,
    width: int,
    rate: int,
    patch_size: int = 16,
    merge_size: int = QWEN_MERGE,
    qwen_patch_size: int = QWEN_PATCH,
    min_pixels: int = QWEN_MIN_PIXELS,
    max_pixels: int = QWEN_MAX_PIXELS,
) -> int:
    """Language-model tokens one frame costs at this rate (after Qwen's 2×2 merger).

    `patch_size` is the backbone's (compressed rates); rate 1 follows Qwen's own resize rules.
    """
    gh, gw = vision_grid(height, width, rate, patch_size, merge_size, qwen_patch_size, min_pixels, max_pixels)
    return (gh // merge_size) * (gw // merge_size)


def merge_order(grid: Tensor, merge_size: int = QWEN_MERGE) -> Tensor:
    """(N, C, H, W) grid → (N, H·W, C) tokens in Qwen's merger-window order (H, W divisible by merge)."""
    n, c, h, w = grid.shape
    if h % merge_size or w % merge_size:
        raise NavmemError(f"grid {h}x{w} is not divisible by the merge size {merge_size}")
    m = merge_size
    x = grid.reshape(n, c, h // m, m, w // m, m)
    # (n, window row, window col, row in window, col in window, c)
    return x.permute(0, 2, 4, 3, 5, 1).reshape(n, h * w, c)


def raster_order(tokens: Tensor, h: int, w: int, merge_size: int = QWEN_MERGE) -> Tensor:
    """Inverse of `merge_order`: (N, H·W, C) window-ordered tokens → (N, C, H, W) grid."""
    n, length, c = tokens.shape
    if length != h * w:
        raise NavmemError(f"{length} tokens do not fill a {h}x{w} grid")
    m = merge_size
    x = tokens.reshape(n, h // m, w // m, m, m, c)
    return x.permute(0, 5, 1, 3, 2, 4).reshape(n, c, h, w)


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
    """Backbone patch grid → Qwen vision-width grid, compressed 4^N (rates 4, 16, 64)."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        rate: int = 16,
        hidden_channels: int | None = None,
        merge_size: int = QWEN_MERGE,
    ) -> None:
        """`in_channels`: backbone width (768 for DINOv3-B); `out_channels`: Qwen vision width (1280)."""
        super().__init__()
        n_blocks = blocks_for_rate(rate)
        if n_blocks == 0:
            raise NavmemError("rate 1 uses Qwen's own patch embedding; a CompressionTokenizer needs 4, 16 or 64")
        self.rate = rate
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.hidden_channels = hidden_channels or in_channels
        self.merge_size = merge_size
        widths = [in_channels] + [self.hidden_channels] * n_blocks
        self.blocks = nn.Sequential(*(CompressionBlock(a, b) for a, b in zip(widths[:-1], widths[1:])))
        self.proj = nn.Conv2d(self.hidden_channels, out_channels, kernel_size=3, stride=1, padding=1)

    def output_grid(self, grid_h: int, grid_w: int) -> tuple[int, int]:
        """Grid (H, W) this tokenizer emits for a backbone grid (grid_h, grid_w)."""
        ph, pw = padded_grid(grid_h, grid_w, self.rate, self.merge_size)
        n = 2 ** len(self.blocks)
        return ph // n, pw // n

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

    def tokens(self, features: Tensor) -> Tensor:
        """Backbone grid → (N, H·W, C_out) tokens in Qwen's merger-window order."""
        return merge_order(self.forward(features), self.merge_size)


def seeded_compressor(
    in_channels: int, out_channels: int, rate: int, hidden_channels: int | None = None, seed: int = 0
) -> CompressionTokenizer:
    """A freshly initialised tokenizer whose weights depend only on `seed`."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return CompressionTokenizer(in_channels, out_channels, rate, hidden_channels)


def run_vision_tower(visual: nn.Module, tokens: Tensor, grid: tuple[int, int]) -> Tensor:
    """Qwen2.5-VL's vision tower from its first block on: (N, H·W, C) merger-ordered tokens → merged.

    The same steps as `Qwen2_5_VisionTransformerPretrainedModel.forward` after its patch embedding,
    using the stock modules and the stock index helpers, for N images of one grid (H, W).
    """
    from transformers.utils.generic import get_max_seqlen
    from transformers.vision_utils import (
        get_vision_attention_seqlens,
        get_vision_position_ids,
        get_vision_window_index,
    )

    n, length, c = tokens.shape
    h, w = grid
    grid_thw = torch.tensor([[1, h, w]] * n, dtype=torch.long, device=tokens.device)
    position_ids = get_vision_position_ids(grid_thw, visual.spatial_merge_size)
    cu_seqlens, max_seqlen = get_vision_attention_seqlens(grid_thw, visual.config)
    window_index, cu_window = get_vision_window_index(
        grid_thw, spatial_merge_size=visual.spatial_merge_size, window_size=visual.window_size,
        patch_size=visual.patch_size,
    )  # fmt: skip
    window_index = window_index.to(tokens.device)
    cu_window = cu_window.to(tokens.device)
    max_window = get_max_seqlen(cu_window, visual.config)
    seq = n * length
    hidden = visual.permute_input_for_window_attn(tokens.reshape(seq, c), window_index, seq_len=seq)
    cos, sin = visual.rotary_emb(hidden, position_ids)
    rope = tuple(visual.permute_input_for_window_attn(f, window_index, seq_len=seq) for f in (cos, sin))
    for i, block in enumerate(visual.blocks):
        full = i in visual.fullatt_block_indexes
        hidden = block(
            hidden,
            cu_seqlens=cu_seqlens if full else cu_window,
            max_seqlen=max_seqlen if full else max_window,
            position_embeddings=rope,
        )
    # contiguous(): for a grid of one merger window the blocks can hand back a strided tensor,
    # which the stock merger's .view() rejects.
    merged = visual.merger(hidden.contiguous())
    return merged[torch.argsort(window_index)]
