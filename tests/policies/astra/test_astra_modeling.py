"""Navigator behaviour: clear errors, what trains, the training loss, padded batches (checkpoints: test_astra_checkpoint)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from navmem.errors import NavmemError
from navmem.policies.astra.prompt import build_navigation_prompt
from navmem.policies.coordinates import format_answer
from navmem.policies.astra.tiny import tiny_navigator


def _batch(tok, nav, frames, answer="The target is at <coordinate>1.25, -3.50</coordinate>."):
    h, w = frames.shape[-2:]
    poses = [((0.5 * i, 0.0, -0.25 * i), 0.1 * i) for i in range(frames.shape[0])]
    return build_navigation_prompt(tok, "find the sofa", poses, nav.tokens_per_frame(h, w), answer=answer)


def test_wrong_frames_are_clear_errors(tok, navigator, frames_of):
    nav = tiny_navigator(rate=16, seed=1, frame_size=(64, 96))
    with pytest.raises(NavmemError, match="64x96"):
        nav.visual_tokens(frames_of(1, 64, 80))
    with pytest.raises(NavmemError, match=r"\(N, 3, H, W\)"):
        nav.visual_tokens(torch.rand(3, 64, 96))
    with pytest.raises(NavmemError, match=r"\[0, 1\]"):
        nav.visual_tokens(frames_of(1, 64, 96) * 255)
    with pytest.raises(NavmemError, match="smaller than one backbone patch"):
        navigator(16).visual_tokens(frames_of(1, 8, 64))
    # Placeholders and frames must agree.
    frames = frames_of(2, 64, 96)
    prompt = _batch(tok, nav, frames)
    with pytest.raises(NavmemError, match="2 image runs"):
        nav.segment_embeddings(prompt.input_ids, frames[:1], 0)


def test_a_random_backbone_can_train_and_its_gradient_is_real(frames_of):
    nav = tiny_navigator(rate=16, seed=2)
    frames = frames_of(2, 64, 96)
    assert not nav.backbone(frames).requires_grad  # frozen: no graph
    nav.configure_training("full", train_vision=True, train_backbone=True)
    assert all(p.requires_grad for p in nav.backbone.parameters())
    weight = nav.backbone.model.embeddings.patch_embeddings.weight
    nav.visual_tokens(frames).square().sum().backward()
    grad = weight.grad.clone()
    assert grad.abs().sum() > 0
    # against a finite difference along the gradient: the backbone's weights drive the visual tokens
    step = 1e-3 * grad / grad.norm()
    with torch.no_grad():
        base = nav.visual_tokens(frames).square().sum()
        weight += step
        moved = nav.visual_tokens(frames).square().sum()
        weight -= step
    assert float(moved - base) == pytest.approx(float((grad * step).sum()), rel=0.05)
    nav.configure_training("full", train_vision=True)  # and back: frozen again
    assert not any(p.requires_grad for p in nav.backbone.parameters())
    assert "backbone." not in " ".join(nav.trainable_state())


def test_what_trains():
    nav = tiny_navigator(rate=16, seed=2, lm_training="full")
    trainable = {n for n, p in nav.named_parameters() if p.requires_grad}
    assert all(n.startswith(("compressor.", "vlm.model.language_model.", "vlm.lm_head.")) for n in trainable)
    assert any(n.startswith("compressor.") for n in trainable)
    assert not any(p.requires_grad for p in nav.backbone.parameters())
    nav.train()
    assert not nav.backbone.training and nav.compressor.training

    lora = tiny_navigator(rate=16, seed=2, lm_training="lora")
    names = {n for n, p in lora.named_parameters() if p.requires_grad}
    lm_names = {n for n in names if n.startswith("vlm.")}
    assert lm_names and all("lora_" in n for n in lm_names)

    frozen = tiny_navigator(rate=16, seed=2, lm_training="frozen", )
    frozen.configure_training("frozen", train_vision=True)
    names = {n for n, p in frozen.named_parameters() if p.requires_grad}
    assert any(n.startswith("vlm.model.visual.blocks.") for n in names)
    assert not any(n.startswith("vlm.model.language_model.") for n in names)
    with pytest.raises(NavmemError, match="lm_training 'half' is not one of 'full', 'lora', 'frozen'"):
        frozen.configure_training("half")
    assert frozen.trainable_state().keys() == {
        n for n, _ in frozen.state_dict().items()
        if n.startswith(("compressor.", "vlm.model.visual.blocks.", "vlm.model.visual.merger."))
    }


def test_loss_counts_only_the_answer_and_trains_the_compressor(tok, frames_of):
    nav = tiny_navigator(rate=16, seed=3)
    frames = frames_of(2, 64, 96)
    prompt = _batch(tok, nav, frames, answer=format_answer("frontier", 0.5, -1.0))
    out = nav(prompt.input_ids[None], frames, labels=prompt.labels[None])
    # Independent loss: next-token cross entropy on the answer positions only.
    logits = out.logits[0, :-1]
    target = prompt.labels[1:]
    keep = target != -100
    expected = F.cross_entropy(logits[keep], target[keep])
    assert torch.allclose(out.loss, expected, atol=1e-6)
    out.loss.backward()
    assert nav.compressor.proj.weight.grad is not None and nav.compressor.proj.weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in nav.backbone.parameters())


def test_batched_forward_with_padding_matches_single_rows(tok, frames_of):
    nav = tiny_navigator(rate=16, seed=4).eval()
    frames = frames_of(3, 64, 96)
    long_p = _batch(tok, nav, frames[:2]).input_ids
    short_p = _batch(tok, nav, frames[2:]).input_ids
    pad = long_p.numel() - short_p.numel()
    ids = torch.stack([long_p, torch.cat([short_p, torch.full((pad,), tok.pad_token_id)])])
    mask = torch.stack([torch.ones_like(long_p), torch.cat([torch.ones_like(short_p), torch.zeros(pad, dtype=torch.long)])])
    with torch.no_grad():
        both = nav(ids, frames, attention_mask=mask).logits
        first = nav(long_p[None], frames[:2]).logits
        second = nav(short_p[None], frames[2:]).logits
    assert (both[0] - first[0]).abs().max() < 1e-5
    assert (both[1, : short_p.numel()] - second[0]).abs().max() < 1e-5
