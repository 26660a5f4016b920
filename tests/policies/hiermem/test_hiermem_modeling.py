"""HierMemPolicy: parity with stock LLaVA-OneVision, the memory's tokens against a hand computation,
one vision-tower pass per distinct frame, batching, loss, parameter groups and trainable weights."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from navmem.errors import NavmemError
from navmem.policies.hiermem.configuration import HierMemConfig
from navmem.policies.hiermem.tiny import tiny_policy

BASE = HierMemConfig(window=2, long_term=3, frame_size=32, train_vision_tower=True)


@pytest.mark.parametrize("n_frames", [1, 5], ids=["one-frame", "five-frames"])
def test_parity_with_stock_llava_onevision(policy_of, frames, n_frames: int) -> None:
    # W covers every frame, both embeddings off: the policy must be stock LLaVA-OneVision's video path
    config = BASE.replace(window=8, temporal_embedding=False, segment_embedding=False)
    policy = policy_of(config)
    samples = [{"frames": frames(n_frames, seed=3), "instruction": "move to the sofa next to the table"}]
    batch = policy.processor.collate(samples)
    with torch.no_grad():
        ours = policy.sequence_logits(batch)
        stock = policy.llava(input_ids=batch["input_ids"], pixel_values_videos=batch["pixel_values"][None]).logits
    assert ours.dtype == torch.float32 and ours.shape == stock.shape
    assert (ours - stock).abs().max().item() < 1e-5
    last = int(batch["last_index"][0])
    with torch.no_grad():
        actions = policy.action_logits(batch)[0]
    assert torch.allclose(actions, stock[0, last, list(policy.processor.action_token_ids)], atol=1e-5)


def _manual_tokens(policy, frames_list):
    """The `<image>` and `<history>` runs recomputed by hand from stock modules and the layout."""
    proc, cfg, llava = policy.processor, policy.config, policy.llava
    px = proc.preprocess(frames_list)
    with torch.no_grad():
        per_frame = llava.model.get_video_features(px[:, None], return_dict=True).pooler_output[:, :-1]  # stock path
        lay = proc.layout(len(frames_list))
        short = per_frame[lay.older_frames :]
        ages = torch.arange(lay.short_frames - 1, -1, -1)
        if policy.time_embedding is not None:
            short = short + policy.time_embedding.weight[ages][:, None]
        if policy.segment_embedding is not None:
            short = short + policy.segment_embedding.weight[0]
        short_run = torch.cat([short.reshape(-1, short.shape[-1]), llava.model.image_newline[None]])
        slots = []
        for j, (s, e) in enumerate(lay.groups):
            feats = per_frame[s:e].mean(dim=1)  # global pooling of each frame (slot_grid 1)
            if cfg.aggregator == "mean_mlp":
                m = feats.mean(dim=0)
                slot = m + policy.slot_mlp.fc2(F.gelu(policy.slot_mlp.fc1(m)))
            else:
                slot = feats[-1]
            if policy.time_embedding is not None:
                slot = slot + policy.time_embedding.weight[cfg.window + 1 + (len(lay.groups) - 1 - j)]
            if policy.segment_embedding is not None:
                slot = slot + policy.segment_embedding.weight[1]
            slots.append(slot)
    return short_run, torch.stack(slots) if slots else None


@pytest.mark.parametrize("aggregator", ["mean_mlp", "none"], ids=["mean-mlp", "none"])
def test_memory_tokens_match_a_hand_computation(policy_of, frames, aggregator: str) -> None:
    policy = policy_of(BASE.replace(aggregator=aggregator))
    fr = frames(9, seed=4)  # 3 short-term, 6 older in 3 groups of 2
    batch = policy.processor.collate([{"frames": fr, "instruction": "go to the bed"}])
    with torch.no_grad():
        embeds = policy.embed(batch)[0]
    short_run, slots = _manual_tokens(policy, fr)
    ids = batch["input_ids"][0]
    got_short = embeds[ids == policy.processor.short_term_token_id]
    got_long = embeds[ids == policy.processor.long_term_token_id]
    assert torch.allclose(got_short, short_run, atol=1e-5)
    assert torch.allclose(got_long, slots, atol=1e-5)
    text = ~((ids == policy.processor.short_term_token_id) | (ids == policy.processor.long_term_token_id))
    assert torch.equal(embeds[text], policy.llava.get_input_embeddings()(ids[text]))


def test_earlier_short_term_frames_pool_to_the_history_grid(policy_of, frames) -> None:
    # history_grid 1: each of the W earlier frames is its tokens' mean, the current frame keeps its 2x2 grid
    policy = policy_of(BASE.replace(history_grid=1))
    fr = frames(5, seed=6)  # 3 short-term (2 earlier + current), 2 older in 2 groups
    batch = policy.processor.collate([{"frames": fr, "instruction": "go to the bed"}])
    with torch.no_grad():
        embeds = policy.embed(batch)[0]
        per_frame = policy.llava.model.get_video_features(policy.processor.preprocess(fr)[:, None],
                                                          return_dict=True).pooler_output[:, :-1]
    time, seg = policy.time_embedding.weight, policy.segment_embedding.weight[0]
    earlier = [per_frame[2 + k].mean(dim=0, keepdim=True) + time[2 - k] + seg for k in range(2)]
    current = per_frame[4] + time[0] + seg
    want = torch.cat([*earlier, current, policy.llava.model.image_newline[None]])
    got = embeds[batch["input_ids"][0] == policy.processor.short_term_token_id]
    assert got.shape == (2 * 1 + 4 + 1, want.shape[-1])
    assert torch.allclose(got, want, atol=1e-5)
    # a grid at least the frame's own pools nothing: the tokens of history_grid 0
    batch0 = policy_of(BASE).processor.collate([{"frames": fr, "instruction": "go to the bed"}])
    with torch.no_grad():
        same = policy_of(BASE.replace(history_grid=3)).embed(batch0)
        assert torch.equal(same, policy_of(BASE).embed(batch0))


def test_embeddings_switch_off_independently(policy_of, frames) -> None:
    fr = frames(6, seed=5)
    outs = {}
    for t in (False, True):
        for s in (False, True):
            policy = policy_of(BASE.replace(temporal_embedding=t, segment_embedding=s))
            assert (policy.time_embedding is not None, policy.segment_embedding is not None) == (t, s)
            with torch.no_grad():
                outs[t, s] = policy.action_logits(policy.processor.collate([{"frames": fr, "instruction": "x"}]))
    # same base weights (same seed), so any difference comes from the embeddings alone
    assert len({tuple(v.flatten().tolist()) for v in outs.values()}) == 4


def test_each_distinct_frame_goes_through_the_tower_once(policy_of, frames) -> None:
    policy = policy_of(BASE)
    fr = frames(7, seed=6)
    samples = [{"frames": fr[: k + 1], "instruction": "go to the chair", "action": k % 4} for k in range(7)]
    seen: list[int] = []
    hook = policy.llava.model.vision_tower.register_forward_hook(lambda m, args, out: seen.append(args[0].shape[0]))
    try:
        with torch.no_grad():
            batched = policy.action_logits(policy.processor.collate(samples))
    finally:
        hook.remove()
    assert seen == [7]  # 28 frame-references, 7 frames, one pass
    with torch.no_grad():
        alone = torch.cat([policy.action_logits(policy.processor.collate([s])) for s in samples])
    assert torch.allclose(batched, alone, atol=1e-5)  # right padding changes nothing


def test_weighted_loss_equals_the_hand_formula(policy_of, frames) -> None:
    policy = policy_of(BASE)
    fr = frames(5, seed=7)
    weights = [1.0, 3.0, 0.5, 2.0]
    samples = [{"frames": fr[: k + 2], "instruction": "go", "action": k, "weight": w} for k, w in enumerate(weights)]
    batch = policy.processor.collate(samples)
    with torch.no_grad():
        logits = policy.action_logits(batch)
        loss = policy.loss(batch)
    ce = -torch.log_softmax(logits, dim=-1)[torch.arange(4), torch.tensor([0, 1, 2, 3])]
    w = torch.tensor([1.0, 3.0, 0.5, 2.0])
    assert torch.allclose(loss, (ce * w).sum() / w.sum(), atol=1e-6)
    with torch.no_grad():
        assert torch.equal(policy(batch, loss=True), loss) and torch.equal(policy(batch), logits)
    # with episode ids: VLN-CE's per-episode normalisation, then the mean over episodes
    grouped = policy.processor.collate([{**s, "episode_id": e} for s, e in zip(samples, "aabb")])
    with torch.no_grad():
        per_episode = policy.loss(grouped)
    want = ((ce[:2] * w[:2]).sum() / w[:2].sum() + (ce[2:] * w[2:]).sum() / w[2:].sum()) / 2
    assert torch.allclose(per_episode, want, atol=1e-6)
    with pytest.raises(NavmemError, match="no 'actions'"):
        policy.loss(policy.processor.collate([{"frames": fr, "instruction": "go"}]))


def test_parameter_groups_respect_frozen_parts() -> None:
    policy = tiny_policy(BASE.replace(train_vision_tower=False, train_language_model=False), seed=1)
    groups = policy.parameter_groups(1e-3, lrs={"memory": 1e-2})
    assert [g["name"] for g in groups] == ["projector", "memory"]
    assert groups[1]["lr"] == 1e-2 and groups[0]["lr"] == 1e-3
    grouped = {id(p) for g in groups for p in g["params"]}
    assert grouped == {id(p) for p in policy.parameters() if p.requires_grad}
    assert not any(p.requires_grad for p in policy.llava.model.vision_tower.parameters())
    assert not any(p.requires_grad for p in policy.llava.model.language_model.parameters())
    with pytest.raises(NavmemError, match="unknown part 'head'"):
        policy.parameter_groups(1e-3, lrs={"head": 1.0})


def test_training_steps_lower_the_loss_and_trainable_weights_round_trip(frames) -> None:
    policy = tiny_policy(BASE, seed=2).train()
    fr = frames(5, seed=8)  # 5 frames: the last sample has one long-term slot
    batch = policy.processor.collate([{"frames": fr[: k + 2], "instruction": "go", "action": k} for k in range(4)])
    opt = torch.optim.AdamW(policy.parameter_groups(1e-3), weight_decay=0.0)
    first = None
    for _ in range(8):
        loss = policy.loss(batch)
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(policy.loss(batch).detach()) < 0.75 * first
    # the frozen-off MLP of a short batch still gets a (zero) gradient, so DDP sees every parameter
    opt.zero_grad()
    policy.loss(policy.processor.collate([{"frames": fr[:1], "instruction": "go", "action": 0}])).backward()
    assert all(p.grad is not None for p in policy.slot_mlp.parameters())

    state = policy.trainable_state_dict()
    fresh = tiny_policy(BASE, seed=9)
    fresh.load_trainable_state_dict(state)
    with torch.no_grad():
        assert torch.allclose(fresh.eval().action_logits(batch), policy.eval().action_logits(batch), atol=1e-6)
    bad = dict(state)
    bad.pop(next(iter(bad)))
    with pytest.raises(NavmemError, match="missing"):
        fresh.load_trainable_state_dict(bad)
    key = next(iter(state))
    with pytest.raises(NavmemError, match="shape"):
        fresh.load_trainable_state_dict({**state, key: torch.zeros(1)})
