"""Streaming KV-cache memory: the navigator's context kept as a transformers `DynamicCache`.

The compressed-memory navigator (AstraNav-Memory) reads one long context
``SYS, INSTR, (P_1, I_1), ..., (P_t, I_t), QUERY`` and answers with a coordinate. Re-reading
hundreds of frames at every decision would cost a full prefill each time, so this module keeps
the key/value cache of the *memory* (prefix + frames so far) and

- `append` runs only the new (pose, frame) segment through the language model, at the M-RoPE
  positions that continue the memory (the navigator's `segment_embeddings(ids, frames, start)`
  gives them), so the past is never recomputed;
- `decide` appends the query, generates the answer greedily, then crops the cache back to the
  memory (`DynamicCache.crop`), so the next step continues from the memory alone;
- a frame cap bounds the context (see `StreamingMemory` for the eviction rule).

The cache's layers are `GrowableLayer`s (`navmem.policies.astra.kv_cache`): they write into a
buffer that grows geometrically instead of concatenating, so a generated token costs what
attention reads, not a copy of the whole cache.

Every segment's input embeddings and *relative* positions are kept beside the cache. M-RoPE
positions are shift-invariant (a segment that starts at `s` has the positions it would have at
0, plus `s`), so a rebuild after eviction or a new instruction re-runs only the language model,
never the vision backbone. `full_sequence()` returns the whole memory as one sequence: the
reference that a cached decision must match (tests) and the cost of a full recompute (bench).

Every entry point runs under `torch.inference_mode` (no autograd bookkeeping at all, ~10 % of a
small model's decision on CPU); the numbers are those of `torch.no_grad`.

Memory tensors are ``(1, L, D)`` embeddings with ``(3, 1, L)`` positions, batch size one: one
agent, one memory.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import torch
from torch import LongTensor, Tensor
from transformers import DynamicCache

from navmem.errors import NavmemError
from navmem.policies.astra.kv_cache import new_cache


@dataclass(frozen=True)
class Segment:
    """One piece of the context as the language model saw it.

    `embeds` is ``(L, D)``; `rel_positions` is ``(3, L)`` relative to the segment's first position;
    `span` is how many positions it consumes (the next segment starts `span` later); `frames` is
    how many frames it holds (0 for text).
    """

    embeds: Tensor
    rel_positions: Tensor
    span: int
    frames: int

    @property
    def length(self) -> int:
        """Number of tokens."""
        return int(self.embeds.shape[0])


@dataclass(frozen=True)
class Decision:
    """The answer to one query: generated token ids and the logits that chose each of them.

    `logits[i]` is the ``(V,)`` distribution that produced `token_ids[i]` (greedy: its argmax).
    """

    token_ids: list[int]
    logits: Tensor


class StreamingModel(Protocol):
    """What the memory needs from a navigator (`QwenNavigator` is one): embedding, logits, cache shape."""

    placeholder_token_ids: tuple[int, ...]
    lm_layers: tuple[int, tuple[str, ...]]

    def parameters(self) -> Any:
        """The model's parameters (their device and dtype are the memory's)."""
        ...

    def segment_embeddings(
        self, input_ids: LongTensor, frames: Tensor | None, start_position: int
    ) -> tuple[Tensor, LongTensor, int]:
        """One segment's (1, L, D) embeddings and (3, 1, L) positions at `start_position`, and the next position."""
        ...

    def lm_logits(
        self, inputs_embeds: Tensor, position_ids: LongTensor, cache: Any = None, attention_mask: Any = None,
        keep: int = 1,
    ) -> Tensor:
        """Logits (keep, V) of the last `keep` tokens, extending `cache` when given."""
        ...


class StreamingMemory:
    """The navigator's memory as a KV cache that grows by one (pose, frame) segment at a time.

    `navigator` is a `StreamingModel` (a `QwenNavigator`): `segment_embeddings` places each piece at
    its M-RoPE position and `lm_logits` runs the language model on it, projecting only the tokens
    whose logits are wanted onto the vocabulary (appending a segment projects one).

    Eviction: at most `max_frames` frames are held. When an append would exceed it, the oldest
    frames are dropped until `max_frames - evict_chunk` remain (the prefix always stays), then the
    cache is rebuilt once from the prefix and the kept segments. Why rebuild rather than delete
    rows of the cache: every later key was rotated at its absolute position and every later
    value was computed attending to the dropped frames, so a spliced cache would match no forward
    pass of the kept sequence; the rebuild restores exact equivalence with a full forward of
    ``prefix + kept frames`` (so training, which sees such sequences, and inference agree). Dropping
    a chunk rather than one frame amortises the rebuild: one prefill every `evict_chunk` appends
    instead of one per step. Oldest-first because AstraNav-Memory's ablation (Tab. 3) finds the recent
    frames the most informative ones.
    """

    def __init__(
        self,
        navigator: StreamingModel,
        max_frames: int | None = 500,
        evict_chunk: int | None = None,
        stop_token_ids: tuple[int, ...] = (),
    ) -> None:
        """`evict_chunk` defaults to a quarter of `max_frames`; `stop_token_ids` end a generated answer."""
        if max_frames is not None and max_frames < 1:
            raise NavmemError(f"max_frames must be >= 1 or None, got {max_frames}")
        if evict_chunk is None:
            evict_chunk = max(1, (max_frames or 4) // 4)
        if max_frames is not None and not 1 <= evict_chunk <= max_frames:
            raise NavmemError(f"evict_chunk must be in [1, max_frames={max_frames}], got {evict_chunk}")
        self.navigator = navigator
        self.max_frames = max_frames
        self.evict_chunk = evict_chunk
        self.stop_token_ids = tuple(int(t) for t in stop_token_ids)
        # An answer never contains visual placeholders: emitted, they would ask for frames that do not
        # exist (an untrained model does emit them), so greedy decoding skips them.
        self.banned_token_ids = tuple(navigator.placeholder_token_ids)
        self._num_layers, self._layer_types = navigator.lm_layers
        self.prefix: Segment | None = None
        self.segments: list[Segment] = []
        self.cache: DynamicCache | None = None
        self.next_position = 0
        self.rebuilds = 0  # how many times the cache was re-prefilled (eviction or new prefix)
        self.evicted_frames = 0
        self._first_parameter: Tensor | None = None

    # ---- state -------------------------------------------------------------------------------

    @property
    def num_frames(self) -> int:
        """Frames currently held in memory."""
        return sum(s.frames for s in self.segments)

    @property
    def context_tokens(self) -> int:
        """Tokens in the memory (prefix + segments): the length of the cache between decisions."""
        prefix = self.prefix.length if self.prefix is not None else 0
        return prefix + sum(s.length for s in self.segments)

    def _device_dtype(self) -> tuple[torch.device, torch.dtype]:
        # the first parameter, found once (walking the modules cost ~0.1 ms per generated token); a
        # module moved later keeps its Parameter objects, so this still reads its device and dtype
        if self._first_parameter is None:
            self._first_parameter = next(iter(self.navigator.parameters()))
        return self._first_parameter.device, self._first_parameter.dtype

    def _embed(self, input_ids: Tensor, frames: Tensor | None, start: int) -> tuple[Segment, Tensor, Tensor]:
        """Embed one piece at `start`; returns its Segment and the absolute (1,L,D)/(3,1,L) tensors."""
        if input_ids.ndim == 1:
            input_ids = input_ids[None]
        if input_ids.ndim != 2 or input_ids.shape[0] != 1 or input_ids.shape[1] == 0:
            raise NavmemError(f"expected a non-empty (1, L) or (L,) id tensor, got shape {tuple(input_ids.shape)}")
        device, _ = self._device_dtype()
        input_ids = input_ids.to(device)
        n_frames = 0
        if frames is not None:
            if frames.ndim == 3:
                frames = frames[None]
            n_frames = int(frames.shape[0])
            frames = frames.to(device)
        embeds, positions, next_position = self.navigator.segment_embeddings(input_ids, frames, start)
        seg = Segment(
            embeds=embeds[0].detach(),
            rel_positions=(positions[:, 0] - start).detach(),
            span=int(next_position) - start,
            frames=n_frames,
        )
        return seg, embeds, positions

    @torch.inference_mode()
    def embed(self, input_ids: Tensor, frames: Tensor | None = None) -> Segment:
        """Embed one piece (text, or a segment with frames) without adding it: for `load`."""
        return self._embed(input_ids, frames, 0)[0]

    def _run(self, embeds: Tensor, positions: Tensor, keep: int) -> Tensor:
        """One language-model pass that extends `self.cache`; logits ``(keep, V)`` of the last `keep` tokens."""
        mask = None
        if embeds.shape[1] == 1 and embeds.device.type == "cpu" and self.cache is not None:
            mask = self._decode_mask(self.cache.get_seq_length() + 1, embeds.device)
        return self.navigator.lm_logits(embeds, positions, cache=self.cache, attention_mask=mask, keep=keep)

    def _decode_mask(self, length: int, device: torch.device) -> dict[str, Tensor]:
        """An explicit all-visible (1, 1, 1, length) mask per layer type, for one-token steps on CPU.

        Why: with no mask, transformers' SDPA path asks torch for `enable_gqa`, which on CPU reads
        the key/value heads once per query head; with a mask it packs the query heads of each
        key/value head into one attention instead ("pack_gqa"), reading the cache once — about 3x
        faster per generated token at 500 frames. A 1-token query may see the whole cache, so the
        mask changes nothing else (the tests compare against a full forward). CUDA keeps the
        mask-free flash path.
        """
        mask = torch.ones(1, 1, 1, length, dtype=torch.bool, device=device)
        return {kind: mask for kind in self._layer_types}

    # ---- building the memory -----------------------------------------------------------------

    @torch.inference_mode()
    def reset(self, prefix_ids: Tensor) -> None:
        """Forget everything and start a memory with this prefix (system prompt + instruction)."""
        self.segments = []
        self.evicted_frames = 0
        self.rebuilds = 0
        self.prefix, _, _ = self._embed(prefix_ids, None, 0)
        self._rebuild()
        self.rebuilds = 0

    @torch.inference_mode()
    def set_prefix(self, prefix_ids: Tensor) -> None:
        """Replace the prefix (a new instruction in a lifelong episode), keeping the frames; one rebuild."""
        if self.prefix is None:
            self.reset(prefix_ids)
            return
        self.prefix, _, _ = self._embed(prefix_ids, None, 0)
        self._rebuild()

    def full_sequence(self, extra: Segment | None = None) -> tuple[Tensor, Tensor]:
        """The memory (optionally followed by `extra`) as one ``(1, L, D)`` sequence and its ``(3, 1, L)`` positions."""
        if self.prefix is None:
            raise NavmemError("the memory has no prefix yet: call reset(prefix_ids) first")
        pieces = [self.prefix, *self.segments] + ([extra] if extra is not None else [])
        embeds, positions, start = [], [], 0
        for seg in pieces:
            embeds.append(seg.embeds)
            positions.append(seg.rel_positions + start)
            start += seg.span
        return torch.cat(embeds)[None], torch.cat(positions, dim=1)[:, None]

    @torch.inference_mode()
    def load(self, prefix: Segment, segments: list[Segment]) -> None:
        """Set the memory to already-embedded pieces and prefill once (benchmarks, resuming a memory)."""
        if self.max_frames is not None and sum(s.frames for s in segments) > self.max_frames:
            raise NavmemError(f"{sum(s.frames for s in segments)} frames exceed max_frames={self.max_frames}")
        self.prefix = prefix
        self.segments = list(segments)
        self._rebuild()

    @torch.inference_mode()
    def rebuild(self) -> None:
        """Prefill the cache again from scratch: what a memory-less agent pays before every decision."""
        if self.prefix is None:
            raise NavmemError("the memory has no prefix yet: call reset(prefix_ids) first")
        self._rebuild()

    def _rebuild(self) -> None:
        """Re-prefill the cache from the prefix and the kept segments (language model only)."""
        embeds, positions = self.full_sequence()
        self.cache = new_cache(self._num_layers)
        self._run(embeds, positions, keep=1)
        self.next_position = self.prefix.span + sum(s.span for s in self.segments)  # type: ignore[union-attr]
        self.rebuilds += 1

    @torch.inference_mode()
    def append(self, segment_ids: Tensor, frames: Tensor) -> None:
        """Add one (pose, frame) segment: its ids hold the image placeholders that `frames` (N,3,H,W) fill."""
        if self.prefix is None or self.cache is None:
            raise NavmemError("the memory has no prefix yet: call reset(prefix_ids) first")
        seg, embeds, positions = self._embed(segment_ids, frames, self.next_position)
        if self.max_frames is not None and seg.frames > self.max_frames:
            raise NavmemError(f"a segment of {seg.frames} frames exceeds max_frames={self.max_frames}")
        if self.max_frames is not None and self.num_frames + seg.frames > self.max_frames:
            self.segments.append(seg)
            self._evict()
            return
        self._run(embeds, positions, keep=1)
        self.segments.append(seg)
        self.next_position += seg.span

    def _evict(self) -> None:
        """Drop the oldest segments down to `max_frames - evict_chunk` frames, then rebuild once."""
        assert self.max_frames is not None
        target = max(self.max_frames - self.evict_chunk, self.segments[-1].frames)
        while self.num_frames > target and len(self.segments) > 1:
            self.evicted_frames += self.segments.pop(0).frames
        self._rebuild()

    # ---- asking the model --------------------------------------------------------------------

    def _crop_to_memory(self) -> None:
        assert self.cache is not None
        extra = self.cache.get_seq_length() - self.context_tokens
        if extra > 0:
            # negative = "remove this many" in transformers 4.x and 5.x alike
            self.cache.crop(-extra)

    @torch.inference_mode()
    def query_logits(self, query_ids: Tensor) -> Tensor:
        """Logits ``(Lq, V)`` at every query token, read from the cached memory; the memory is left unchanged."""
        if self.prefix is None or self.cache is None:
            raise NavmemError("the memory has no prefix yet: call reset(prefix_ids) first")
        seg, embeds, positions = self._embed(query_ids, None, self.next_position)
        try:
            return self._run(embeds, positions, keep=seg.length)
        finally:
            self._crop_to_memory()

    @torch.inference_mode()
    def decide(self, query_ids: Tensor, max_new_tokens: int = 32) -> Decision:
        """Append the query, generate greedily up to a stop token or `max_new_tokens`, crop back to the memory."""
        if self.prefix is None or self.cache is None:
            raise NavmemError("the memory has no prefix yet: call reset(prefix_ids) first")
        if max_new_tokens < 1:
            raise NavmemError(f"max_new_tokens must be >= 1, got {max_new_tokens}")
        device, _ = self._device_dtype()
        seg, embeds, positions = self._embed(query_ids, None, self.next_position)
        position = self.next_position + seg.span
        tokens: list[int] = []
        step_logits: list[Tensor] = []
        try:
            logits = self._run(embeds, positions, keep=1)[-1]
            while True:
                choice = logits.clone()
                choice[list(self.banned_token_ids)] = float("-inf")
                token = int(torch.argmax(choice))
                tokens.append(token)
                step_logits.append(logits.float().cpu())
                if token in self.stop_token_ids or len(tokens) >= max_new_tokens:
                    break
                ids = torch.tensor([[token]], device=device)
                _, embeds, positions = self._embed(ids, None, position)
                position += 1
                logits = self._run(embeds, positions, keep=1)[-1]
        finally:
            self._crop_to_memory()
        return Decision(token_ids=tokens, logits=torch.stack(step_logits))

    @torch.inference_mode()
    def score(self, query_ids: Tensor, continuations: Sequence[Sequence[int]]) -> list[float]:
        """Log-probability of each continuation (token ids) after the query, teacher-forced; memory unchanged.

        The query is read once; each continuation runs from the query's cache and is cropped off
        again, so K candidates cost one query pass plus K short ones (a multiple-choice answer).
        """
        if self.prefix is None or self.cache is None:
            raise NavmemError("the memory has no prefix yet: call reset(prefix_ids) first")
        if not continuations or any(len(c) == 0 for c in continuations):
            raise NavmemError("score needs at least one continuation, each of at least one token")
        device, _ = self._device_dtype()
        seg, embeds, positions = self._embed(query_ids, None, self.next_position)
        start = self.next_position + seg.span
        try:
            first = torch.log_softmax(self._run(embeds, positions, keep=1)[-1].float(), dim=-1)
            queried = self.cache.get_seq_length()
            scores = []
            for ids in continuations:
                total = float(first[int(ids[0])])
                if len(ids) > 1:
                    _, c_embeds, c_positions = self._embed(torch.tensor([list(ids[:-1])], device=device), None, start)
                    logp = torch.log_softmax(self._run(c_embeds, c_positions, keep=len(ids) - 1).float(), dim=-1)
                    total += float(logp[torch.arange(len(ids) - 1), torch.tensor(list(ids[1:]))].sum())
                    self.cache.crop(queried)
                scores.append(total)
            return scores
        finally:
            self._crop_to_memory()

    @torch.inference_mode()
    def recompute_logits(self, query_ids: Tensor) -> Tensor:
        """Logits ``(Lq, V)`` at the query tokens from a full forward of memory + query, without any cache.

        This is what a memory-less agent pays per decision (a full prefill); the streaming path
        must give the same numbers.
        """
        if self.prefix is None:
            raise NavmemError("the memory has no prefix yet: call reset(prefix_ids) first")
        seg, _, _ = self._embed(query_ids, None, self.next_position)
        embeds, positions = self.full_sequence(extra=seg)
        saved, self.cache = self.cache, None
        try:
            return self._run(embeds, positions, keep=seg.length)
        finally:
            self.cache = saved
