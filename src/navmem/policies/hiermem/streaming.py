"""Streaming inference: one frame in, four action logits out, without recomputing what did not change.

Move-to-Anything's "prefix caching and sliding-window updates" (§4.1), as `HierMemState`:

* **each frame through the vision tower once**: its pooled short-term features are kept while it is
  in the window (the last W + 1 frames), its long-term feature (slot_grid² vectors) for the rest of
  the episode — memory O(W·S + T·g²·D), not O(T·S·D);
* **long-term slots from cached features**: a group's slot is kept, keyed by its frame range, until
  the grouping changes that range; only new ranges go through the aggregator;
* **prefix KV cache**: the prompt's text before `<history>` (system, task, instruction) runs through
  the language model once per instruction; each step crops the cache back to it and runs only the
  memory tokens and the question.

A full recompute of step t would encode all t frames and run the whole prompt; `stats` counts both,
so the saving can be stated in numbers. Measured with Move-to-Anything's layout (W=8, 196 tokens a frame at
384², M=1568 slots; a tiny random tower and LM, which changes no count) over a 100-step episode:
1 frame through the tower per step against 50.5 on average (t at step t), and 1767 LM tokens per
step against 1816 — the prefix is only ~50 tokens, because the window's 9 × 196 + 1 tokens must run
every step (their ages, and so E_time, shift as the window slides). The LM's work per step is bounded
by (W + 1)·S + 1 + M tokens, where keeping every frame in full would cost T·S (19,600 at step 100). The logits equal `HierMemPolicy.action_logits` on the whole
history (up to float rounding), which the tests check.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from navmem.errors import NavmemError


@dataclass
class StreamStats:
    """Work done, and what recomputing every step from scratch would have done."""

    steps: int = 0
    vision_frames: int = 0  # frames through the vision tower
    lm_tokens: int = 0  # tokens through the language model (prefix rebuilds included)
    full_vision_frames: int = 0  # the same for a full recompute at every step
    full_lm_tokens: int = 0
    slots_computed: int = 0  # long-term slots through the aggregator
    prefix_builds: int = 0


class HierMemState:
    """The streaming memory of one episode for a `HierMemPolicy` (eval mode, no gradients)."""

    def __init__(self, policy: Any) -> None:
        """Bind to `policy`; call `reset(instruction)` before the first `step`."""
        self.policy = policy
        self.processor = policy.processor
        self.stats = StreamStats()
        self._instruction: str | None = None
        self._clear_frames()

    def _clear_frames(self) -> None:
        self.num_frames = 0
        self._short: list[Tensor] = []  # (S', D) per frame, the last W + 1 only
        self._pooled: list[Tensor] = []  # (g², D) per frame, every frame
        self._slots: dict[tuple[int, int], Tensor] = {}

    # ---- episode and instruction ---------------------------------------------------------------
    def reset(self, instruction: str) -> None:
        """New episode: no frames, the prefix of `instruction` cached."""
        self._clear_frames()
        self._instruction = None
        self.set_instruction(instruction)

    def set_instruction(self, instruction: str) -> None:
        """A new (sub-goal) instruction: rebuild the prefix cache, keep every frame's features."""
        if instruction == self._instruction:
            return
        from transformers import DynamicCache

        prefix, self._middle, self._suffix = self.processor.prompt_pieces(instruction)
        lm = self.policy.llava.model.language_model
        self._cache = DynamicCache(config=self.policy.llava.config.text_config)
        with torch.no_grad():
            ids = torch.tensor([prefix], device=self.policy.action_ids.device)
            lm(inputs_embeds=self.policy.llava.get_input_embeddings()(ids), cache=self._cache, use_cache=True)
        self._prefix_len = len(prefix)
        self._instruction = instruction
        self.stats.lm_tokens += len(prefix)
        self.stats.prefix_builds += 1

    # ---- steps ---------------------------------------------------------------------------------
    def push(self, frame: Any) -> None:
        """Add the newest frame (uint8 H×W×3): one vision-tower call, then slide the window."""
        if self._instruction is None:
            raise NavmemError("HierMemState.push called before reset(instruction)")
        with torch.no_grad():
            features = self.policy.encode_frames(self.processor.preprocess([frame]))
            pooled = self.policy.pool_frames(features)
        self.push_encoded(features[0], pooled[0])

    def push_encoded(self, features: Tensor, pooled: Tensor) -> None:
        """Add the newest frame from its tower output: `features` (S', D) and `pooled` (g², D), one row of
        `encode_frames` / `pool_frames` (a batch of several episodes' frames: `push_many`)."""
        if self._instruction is None:
            raise NavmemError("HierMemState.push called before reset(instruction)")
        self._pooled.append(pooled)
        self._short.append(features)
        keep = self.policy.config.window + 1
        if len(self._short) > keep:
            del self._short[: len(self._short) - keep]
        self.num_frames += 1
        self.stats.vision_frames += 1

    def action_logits(self) -> Tensor:
        """(4,) action logits for the history pushed so far."""
        policy = self.policy
        with torch.no_grad():
            rest = self.rest_embeds()[None]
            _crop(self._cache, self._prefix_len)
            out = policy.llava.model.language_model(inputs_embeds=rest, cache=self._cache, use_cache=True)
            logits = policy.action_head(out.last_hidden_state[0, -1])
        self._count_step(int(rest.shape[1]))
        return logits

    def rest_embeds(self) -> Tensor:
        """(R, D): what runs after the cached prefix this step (long-term slots, the window, the question)."""
        if self.num_frames == 0:
            raise NavmemError("HierMemState.action_logits needs at least one frame (push the current view first)")
        policy = self.policy
        layout = self.processor.layout(self.num_frames)
        with torch.no_grad():
            short = torch.stack(self._short[-layout.short_frames :])
            slots = self._slots_for(layout.groups)
            short_tokens, long_tokens = policy.visual_tokens(short, slots)
            embed = policy.llava.get_input_embeddings()
            device = policy.action_ids.device
            middle = embed(torch.tensor(self._middle, device=device, dtype=torch.long))
            suffix = embed(torch.tensor(self._suffix, device=device, dtype=torch.long))
            return torch.cat([long_tokens.to(middle.dtype), middle, short_tokens.to(middle.dtype), suffix])

    def _count_step(self, rest_tokens: int) -> None:
        self.stats.steps += 1
        self.stats.lm_tokens += rest_tokens
        self.stats.full_lm_tokens += self._prefix_len + rest_tokens
        self.stats.full_vision_frames += self.num_frames

    def step(self, frame: Any) -> Tensor:
        """Push `frame`, then the action logits (4,)."""
        self.push(frame)
        return self.action_logits()

    def _slots_for(self, groups: tuple[tuple[int, int], ...]) -> Tensor:
        """Slots of `groups`, reusing every range already aggregated; ranges no longer used are dropped."""
        policy = self.policy
        dim = policy.hidden_size
        if not groups:
            ref = self._short[-1]
            return ref.new_zeros((0, policy.config.slot_tokens, dim))
        missing = [g for g in groups if g not in self._slots]
        if missing:
            pooled = torch.stack(self._pooled[: groups[-1][1]])
            for group, slot in zip(missing, policy.make_slots(pooled, missing)):
                self._slots[group] = slot
            self.stats.slots_computed += len(missing)
        self._slots = {g: self._slots[g] for g in groups}
        return torch.stack([self._slots[g] for g in groups])


def push_many(states: list[HierMemState], frames: list[Any]) -> None:
    """`state.push(frame)` for each pair with one vision-tower call for all the frames (episodes served
    together). All states share one policy; each row of a batch equals its own call (the tests compare
    bits), so batching changes no action."""
    if not states:
        return
    policy = states[0].policy
    if any(s.policy is not policy for s in states):
        raise NavmemError("push_many: the states belong to different policies")
    with torch.no_grad():
        features = policy.encode_frames(policy.processor.preprocess(list(frames)))
        pooled = policy.pool_frames(features)
    for i, state in enumerate(states):
        state.push_encoded(features[i].clone(), pooled[i].clone())  # a row alone: the batch is freed


def logits_many(states: list[HierMemState]) -> list[Tensor]:
    """`state.action_logits()` for each state; states whose prefix and step have the same lengths run
    through the language model as one batch (their prefix caches stacked, nothing padded), each row
    equal to its own call (the tests compare bits). One policy for all."""
    out: list[Tensor | None] = [None] * len(states)
    rests = [s.rest_embeds() for s in states]
    shapes: dict[tuple[int, int], list[int]] = {}
    for i, (state, rest) in enumerate(zip(states, rests)):
        shapes.setdefault((state._prefix_len, int(rest.shape[0])), []).append(i)
    for indices in shapes.values():
        group = [states[i] for i in indices]
        if len(group) == 1 or not _stackable(group):
            for i in indices:
                out[i] = states[i].action_logits()
            continue
        policy = group[0].policy
        from transformers import DynamicCache

        with torch.no_grad():
            cache = DynamicCache(config=policy.llava.config.text_config)
            length = group[0]._prefix_len
            for layer in range(len(group[0]._cache.layers)):
                keys = torch.cat([s._cache.layers[layer].keys[:, :, :length] for s in group])
                values = torch.cat([s._cache.layers[layer].values[:, :, :length] for s in group])
                cache.update(keys, values, layer)
            hidden = policy.llava.model.language_model(inputs_embeds=torch.stack([rests[i] for i in indices]),
                                                       cache=cache, use_cache=True).last_hidden_state  # fmt: skip
            for row, i in enumerate(indices):
                out[i] = policy.action_head(hidden[row, -1])  # a row alone, as the single call takes it
                states[i]._count_step(int(rests[i].shape[0]))
    return out  # type: ignore[return-value]


def _stackable(states: list[HierMemState]) -> bool:
    """Whether the states' caches are plain full-attention layers of one policy (what stacking assumes)."""
    policy = states[0].policy
    return all(s.policy is policy for s in states) and all(
        type(layer).__name__ == "DynamicLayer" for s in states for layer in s._cache.layers)


def _crop(cache: Any, length: int) -> None:
    """Drop cached positions past `length` (the prefix)."""
    extra = int(cache.get_seq_length()) - length
    if extra > 0:
        cache.crop(-extra)
