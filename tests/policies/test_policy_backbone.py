"""VisionBackbone: patch grids without CLS/register tokens, own normalisation, frozen by default, micro-batched."""

from __future__ import annotations

import pytest
import torch
from transformers import Dinov2Config, Dinov2WithRegistersConfig, SiglipVisionConfig

from navmem.errors import NavmemError
from navmem.policies.backbone import VisionBackbone
from navmem.policies.astra.tiny import tiny_backbone_config

SMALL = {"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1, "num_attention_heads": 2}


def _configs():
    yield "dinov3", tiny_backbone_config(), 1 + 4
    yield "dinov2", Dinov2Config(patch_size=14, image_size=56, **SMALL), 1
    yield "dinov2_reg", Dinov2WithRegistersConfig(patch_size=14, image_size=56, num_register_tokens=2, **SMALL), 3
    yield "siglip", SiglipVisionConfig(patch_size=16, image_size=64, **SMALL), 0


@pytest.mark.parametrize("name,config,prefix", list(_configs()), ids=lambda v: v if isinstance(v, str) else "")
def test_patch_grid_equals_hf_tokens_after_prefix(name, config, prefix, frames_of):
    bb = VisionBackbone.from_config(config, micro_batch=2)
    p = bb.patch_size
    frames = frames_of(3, 4 * p + 3, 5 * p, seed=1)  # partial patch rows are floored away
    grid = bb(frames)
    assert grid.shape == (3, 32, 4, 5)
    # Independent computation: the HF model on manually normalised pixels, tokens after the prefix.
    mean = torch.tensor(bb.image_mean.flatten().tolist()).view(1, 3, 1, 1)
    std = torch.tensor(bb.image_std.flatten().tolist()).view(1, 3, 1, 1)
    kwargs = {"interpolate_pos_encoding": True} if name == "siglip" else {}
    with torch.no_grad():
        tokens = bb.model(pixel_values=(frames - mean) / std, **kwargs).last_hidden_state
    assert tokens.shape[1] == prefix + 20
    expected = tokens[:, prefix:].reshape(3, 4, 5, 32).permute(0, 3, 1, 2)
    assert torch.allclose(grid, expected, atol=1e-5)


def test_frozen_and_micro_batch_invariant(frames_of):
    bb = VisionBackbone.from_config(tiny_backbone_config(), micro_batch=1)
    parent = torch.nn.Sequential(bb)
    parent.train()
    assert not bb.training and not bb.model.training
    assert not any(p.requires_grad for p in bb.parameters())
    frames = frames_of(3, 48, 64).requires_grad_(True)
    out = bb(frames)
    assert not out.requires_grad
    bb.micro_batch = 16
    assert torch.allclose(bb(frames), out, atol=1e-6)


def test_normalisation_defaults_by_family():
    assert VisionBackbone.from_config(tiny_backbone_config()).image_mean.flatten().tolist() == pytest.approx(
        [0.485, 0.456, 0.406]
    )
    sig = VisionBackbone.from_config(SiglipVisionConfig(patch_size=16, image_size=64, **SMALL))
    assert sig.image_std.flatten().tolist() == pytest.approx([0.5, 0.5, 0.5])


def test_save_load_round_trip(tmp_path, frames_of):
    bb = VisionBackbone.from_config(tiny_backbone_config(), seed=4)
    bb.save_pretrained(tmp_path / "bb")
    frames = frames_of(2, 32, 48)
    also = VisionBackbone.from_pretrained(tmp_path / "bb")
    assert torch.equal(bb(frames), also(frames))
    assert also.image_mean.flatten().tolist() == bb.image_mean.flatten().tolist()


def test_bad_inputs(frames_of):
    bb = VisionBackbone.from_config(tiny_backbone_config())
    with pytest.raises(NavmemError, match=r"\(N, 3, H, W\)"):
        bb(torch.rand(2, 1, 32, 32))
    with pytest.raises(NavmemError, match="smaller than one backbone patch"):
        bb(frames_of(1, 8, 32))
    with pytest.raises(NavmemError, match="not supported"):
        VisionBackbone.from_config(_Fake())


class _Fake:
    """A config of an unsupported family."""

    model_type = "bert"
