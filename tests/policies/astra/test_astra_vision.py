"""Token counts from real forwards, Qwen's resize rules, token order and the compression tokenizer."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from transformers import Qwen2VLImageProcessor
from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import smart_resize

from navmem.errors import NavmemError
from navmem.policies.astra.vision import (
    merge_order,
    qwen_pixel_patches,
    qwen_resized_size,
    raster_order,
    tokens_per_frame,
)
from navmem.policies.compression import CompressionTokenizer, padded_grid

SIZES = [(720, 640), (224, 224), (480, 640), (250, 330), (96, 64)]


def test_seed_token_counts_for_720x640():
    assert tokens_per_frame(720, 640, 1) == 598
    assert tokens_per_frame(720, 640, 4) == 120
    assert tokens_per_frame(720, 640, 16) == 30
    assert tokens_per_frame(720, 640, 64) == 9  # (45, 40) padded to (48, 48) → 6x6 → 3x3


def test_598_from_qwens_own_image_processor():
    img = np.zeros((720, 640, 3), dtype=np.uint8)
    grid = Qwen2VLImageProcessor()(images=[img], return_tensors="pt")["image_grid_thw"][0]
    assert int(grid.prod()) // 4 == 598


@pytest.mark.parametrize("rate", [1, 4, 16, 64])
def test_tokens_per_frame_matches_forward(navigator, frames_of, rate):
    nav = navigator(rate)
    for h, w in SIZES:
        tokens = nav.visual_tokens(frames_of(1, h, w))
        assert tokens.shape[1] == nav.tokens_per_frame(h, w) == tokens_per_frame(h, w, rate), (h, w)
        assert tokens.shape[2] == nav.vlm.config.text_config.hidden_size


def test_qwen_resized_size_matches_hf_smart_resize():
    rng = np.random.default_rng(0)
    for h, w in [*SIZES, *rng.integers(20, 2400, size=(40, 2)).tolist(), (10, 10), (4000, 3000)]:
        assert qwen_resized_size(h, w) == smart_resize(h, w, factor=28, min_pixels=56 * 56, max_pixels=28 * 28 * 1280)


def test_merge_order_is_qwens_patch_order():
    """Our raster patches regrouped by `merge_order` equal the stock processor's pixel_values."""
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, size=(112, 84, 3), dtype=np.uint8)
    stock = Qwen2VLImageProcessor()(images=[img], return_tensors="pt")
    frames = torch.from_numpy(img).permute(2, 0, 1)[None].float() / 255.0
    patches, (hp, wp) = qwen_pixel_patches(frames)
    assert stock["image_grid_thw"][0].tolist() == [1, hp, wp]
    grid = patches.reshape(1, hp, wp, -1).permute(0, 3, 1, 2)
    ours = merge_order(grid)[0]
    assert torch.allclose(ours, stock["pixel_values"], atol=1e-5)


def test_raster_order_inverts_merge_order():
    grid = torch.arange(2 * 3 * 6 * 4, dtype=torch.float32).reshape(2, 3, 6, 4)
    assert torch.equal(raster_order(merge_order(grid), 6, 4), grid)
    # The first four tokens are the top-left 2x2 window in raster order.
    firsts = merge_order(grid)[0, :4, 0].tolist()
    assert firsts == [grid[0, 0, 0, 0].item(), grid[0, 0, 0, 1].item(), grid[0, 0, 1, 0].item(), grid[0, 0, 1, 1].item()]


def test_padding_rule():
    assert padded_grid(45, 40, 4) == (48, 40)
    assert padded_grid(45, 40, 16) == (48, 40)
    assert padded_grid(45, 40, 64) == (48, 48)


def test_compressor_blocks_and_padding_values():
    comp = CompressionTokenizer(8, 12, rate=16, hidden_channels=10).eval()
    assert len(comp.blocks) == 2
    feats = torch.randn(3, 8, 45, 40)
    out = comp(feats)
    assert out.shape == (3, 12, 12, 10)
    # Padding is zeros at the bottom/right: the explicit padded input gives the same output.
    padded = torch.zeros(3, 8, 48, 40)
    padded[:, :, :45] = feats
    assert torch.allclose(comp.proj(comp.blocks(padded)), out)
    assert merge_order(out).shape == (3, 120, 12)


def test_bad_rates_are_rejected():
    for bad in (2, 8, 0, 256):
        with pytest.raises(NavmemError, match="rate"):
            tokens_per_frame(720, 640, bad)
    with pytest.raises(NavmemError, match="rate 1"):
        CompressionTokenizer(8, 8, rate=1)
