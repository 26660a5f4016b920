"""HierMemState: step-by-step logits equal a full recompute, with one vision-tower call per step."""

from __future__ import annotations

import pytest
import torch

from navmem.errors import NavmemError
from navmem.policies.hiermem.configuration import HierMemConfig
from navmem.policies.hiermem.streaming import HierMemState

CONFIGS = {
    "mean-mlp": HierMemConfig(window=2, long_term=3, frame_size=32),
    "none": HierMemConfig(window=2, long_term=3, frame_size=32, aggregator="none"),
    "tokens-grid2": HierMemConfig(window=1, long_term=8, long_term_unit="tokens", slot_grid=2, frame_size=32),
    "no-memory": HierMemConfig(window=0, long_term=0, frame_size=32),
    "history-grid1": HierMemConfig(window=3, long_term=3, frame_size=32, history_grid=1),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_streaming_equals_full_recompute(policy_of, frames, name: str) -> None:
    policy = policy_of(CONFIGS[name])
    fr = frames(11, seed=10)
    state = HierMemState(policy)
    state.reset("go to the bed")
    worst = 0.0
    tower_calls: list[int] = []
    hook = policy.llava.model.vision_tower.register_forward_hook(lambda m, a, o: tower_calls.append(a[0].shape[0]))
    try:
        for k, frame in enumerate(fr):
            instruction = "go to the bed" if k < 7 else "find the sofa in the living room"
            state.set_instruction(instruction)  # a sub-goal change at step 7 keeps the frames
            got = state.step(frame)
            with torch.no_grad():
                full = policy.processor.collate([{"frames": fr[: k + 1], "instruction": instruction}])
                want = policy.action_logits(full)[0]
            worst = max(worst, (got - want).abs().max().item())
    finally:
        hook.remove()
    assert worst < 1e-5
    st = state.stats
    # the full recomputes above made 11 tower calls of 1..11 frames; the state made 11 of one frame
    assert tower_calls[::2] == [1] * 11 and tower_calls[1::2] == list(range(1, 12))
    assert st.vision_frames == 11 and st.full_vision_frames == sum(range(1, 12))
    assert st.prefix_builds == 2 and st.lm_tokens < st.full_lm_tokens


def test_slots_are_reused_while_their_range_holds(policy_of, frames) -> None:
    policy = policy_of(HierMemConfig(window=1, long_term=4, frame_size=32))
    state = HierMemState(policy)
    state.reset("go")
    for frame in frames(6, seed=11):  # older frames 0..4: each a new one-frame slot, nothing recomputed
        state.step(frame)
    assert state.stats.slots_computed == 4
    state.step(frames(1, seed=12)[0])  # 5 older frames in 4 slots: [0,1) [1,2) [2,3) [3,5): one new range
    assert state.stats.slots_computed == 5


def test_state_refuses_use_before_reset_or_without_frames(policy_of, frames) -> None:
    state = HierMemState(policy_of(CONFIGS["mean-mlp"]))
    with pytest.raises(NavmemError, match="before reset"):
        state.push(frames(1)[0])
    state.reset("go")
    with pytest.raises(NavmemError, match="at least one frame"):
        state.action_logits()
