"""Qwen2.5-VL's vision side: its resize rules, token order, pixel patches and the vision-tower runner.

Rate 1× is no compressor at all: Qwen's own patch embedding on raw pixels, resized by Qwen's image
processor rules (`qwen_resized_size`: sides rounded to multiples of 28 within a pixel budget); a
720×640 frame becomes 728×644 → a 52×46 patch grid → 598 tokens. Compressed rates feed the
compression tokenizer's grid (`navmem.policies.compression`) to Qwen's *first vision block* in place of
its patch embedding, and Qwen's stock 2×2 patch merger then divides the count by 4.

Token order: Qwen's vision tower expects its patches grouped by merger window — for each 2×2 window
in raster order of windows, its four patches in raster order (see `Qwen2VLImageProcessor.patchify`).
`merge_order` produces exactly that sequence from a (N, C, H, W) grid; `raster_order` inverts it;
`run_vision_tower` sends such tokens through Qwen's stock vision blocks and merger.

`qwen_pixel_patches` prepares raw pixels exactly as `Qwen2VLImageProcessor` does — resize to the
`smart_resize` size (bicubic), normalise with Qwen's CLIP mean/std, cut 14×14 patches, repeat each
patch over the temporal patch of 2 — but returns them in *raster* order (the navigator regroups them
into merger windows itself, the same way it does for compressed grids).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navmem.errors import NavmemError
from navmem.policies.compression import blocks_for_rate, padded_grid

# Qwen2.5-VL image-processor defaults (preprocessor_config.json of Qwen/Qwen2.5-VL-3B-Instruct).
QWEN_PATCH = 14
QWEN_MERGE = 2
QWEN_MIN_PIXELS = 56 * 56
QWEN_MAX_PIXELS = 28 * 28 * 1280
# OPENAI CLIP normalisation, which Qwen2.5-VL's image processor uses.
QWEN_IMAGE_MEAN = (0.48145466, 0.4578275, 0.40821073)
QWEN_IMAGE_STD = (0.26862954, 0.26130258, 0.27577711)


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
    if rate == 1:  # Qwen's own patch embedding on resized pixels
        h, w = qwen_resized_size(height, width, qwen_patch_size * merge_size, min_pixels, max_pixels)
        return h // qwen_patch_size, w // qwen_patch_size
    gh, gw = height // patch_size, width // patch_size
    if gh < 1 or gw < 1:
        raise NavmemError(f"frame {height}x{width} is smaller than one backbone patch ({patch_size} px)")
    ph, pw = padded_grid(gh, gw, rate, merge_size)
    n = 2 ** blocks_for_rate(rate)
    return ph // n, pw // n


def tokens_per_frame(height: int, width: int, rate: int, merge_size: int = QWEN_MERGE, **geometry: int) -> int:
    """Language-model tokens one frame costs at this rate (after Qwen's 2×2 merger).

    `geometry` is `vision_grid`'s other keywords (patch_size, the backbone's for compressed rates;
    qwen_patch_size, min_pixels, max_pixels: rate 1 follows Qwen's own resize rules), passed on
    rather than restated so the two cannot disagree on a default.
    """
    gh, gw = vision_grid(height, width, rate, merge_size=merge_size, **geometry)
    return (gh // merge_size) * (gw // merge_size)


def check_frames(frames: Tensor, frame_size: tuple[int, int] | None, patch_size: int | None) -> None:
    """Refuse frames that are not float (N, 3, H, W) in [0, 1] of `frame_size` (when set), or are smaller than
    one backbone patch (`patch_size`, None at rate 1), naming what is wrong."""
    if not isinstance(frames, Tensor) or frames.ndim != 4 or frames.shape[1] != 3:
        shape = tuple(frames.shape) if isinstance(frames, Tensor) else type(frames).__name__
        raise NavmemError(f"frames must be a float tensor (N, 3, H, W), got {shape}")
    if not frames.is_floating_point():
        raise NavmemError(f"frames must be float in [0, 1], got dtype {frames.dtype}")
    h, w = frames.shape[-2:]
    if frame_size is not None and (h, w) != tuple(frame_size):
        raise NavmemError(f"frames are {h}x{w} but this navigator takes {frame_size[0]}x{frame_size[1]} (H x W) frames")
    if patch_size is not None and (h < patch_size or w < patch_size):
        raise NavmemError(f"frames {h}x{w} are smaller than one backbone patch ({patch_size} px)")
    if frames.numel() and (float(frames.min()) < -1e-3 or float(frames.max()) > 1.0 + 1e-3):
        raise NavmemError("frames must hold values in [0, 1] (divide uint8 images by 255)")


def check_backbone_features(features: Tensor, frame_size: tuple[int, int] | None, channels: int, patch_size: int) -> None:
    """Refuse backbone features (cached in place of frames) that are not float (N, `channels`, Hp, Wp), with
    the patch grid of `frame_size` frames when that is set."""
    if not isinstance(features, Tensor) or features.ndim != 4 or not features.is_floating_point():
        shape = tuple(features.shape) if isinstance(features, Tensor) else type(features).__name__
        raise NavmemError(f"backbone_features must be a float tensor (N, C, Hp, Wp), got {shape}")
    n, c, hp, wp = features.shape
    if c != channels:
        raise NavmemError(f"backbone_features have {c} channels but the navigator's backbone gives {channels}")
    if frame_size is not None and (hp, wp) != (frame_size[0] // patch_size, frame_size[1] // patch_size):
        raise NavmemError(f"backbone_features are a {hp}x{wp} patch grid but this navigator's {frame_size[0]}x"
                          f"{frame_size[1]} frames give {frame_size[0] // patch_size}x{frame_size[1] // patch_size}")
    if hp < 1 or wp < 1:
        raise NavmemError(f"backbone_features hold an empty {hp}x{wp} patch grid")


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


def qwen_pixel_patches(
    frames: Tensor,
    image_mean: Sequence[float] = QWEN_IMAGE_MEAN,
    image_std: Sequence[float] = QWEN_IMAGE_STD,
    patch_size: int = 14,
    temporal_patch_size: int = 2,
    merge_size: int = 2,
    min_pixels: int = QWEN_MIN_PIXELS,
    max_pixels: int = QWEN_MAX_PIXELS,
) -> tuple[Tensor, tuple[int, int]]:
    """Frames (N, 3, H, W) in [0, 1] → (N·Hp·Wp, 3·T·P·P) flattened patches in raster order, (Hp, Wp).

    The flattening of each patch is (channel, temporal, row, col), what Qwen's Conv3d patch embed reads.
    """
    n, c, h, w = frames.shape
    rh, rw = qwen_resized_size(h, w, patch_size * merge_size, min_pixels, max_pixels)
    x = frames
    if (rh, rw) != (h, w):
        # Qwen resizes with bicubic on the 0-255 image and clips; do the same in [0, 1].
        x = F.interpolate(x, size=(rh, rw), mode="bicubic", align_corners=False, antialias=True).clamp(0.0, 1.0)
    mean = torch.tensor(image_mean, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(image_std, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    x = (x - mean) / std
    hp, wp = rh // patch_size, rw // patch_size
    p = patch_size
    x = x.reshape(n, c, hp, p, wp, p).permute(0, 2, 4, 1, 3, 5)  # (n, hp, wp, c, p, p)
    x = x.unsqueeze(4).expand(-1, -1, -1, -1, temporal_patch_size, -1, -1)
    return x.reshape(n * hp * wp, c * temporal_patch_size * p * p), (hp, wp)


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
