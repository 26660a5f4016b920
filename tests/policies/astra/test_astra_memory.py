"""Streaming KV-cache memory: cached decisions equal a full forward of the same sequence.

The reference is the navigator's own whole-prompt `forward(input_ids, frames)`, which embeds the
concatenated prompt in one call and numbers the M-RoPE positions from scratch, so it shares no
code path with the memory's per-segment cache, relative positions or cropping.
"""

from __future__ import annotations

import pytest
import torch

from navmem.errors import NavmemError
from navmem.policies.astra.kv_cache import GrowableLayer, new_cache
from navmem.policies.astra.memory import StreamingMemory
from navmem.policies.astra.tiny import tiny_navigator

H, W = 96, 128  # small frames; rate 4 still gives several tokens each (checked below)


@pytest.fixture(scope="module")
def nav() -> torch.nn.Module:
    """A tiny fp32 navigator at rate 4 (several tokens per small frame)."""
    return tiny_navigator(rate=4, seed=3).eval()


class Script:
    """Random prompt pieces with the navigator's image placeholders; the ground truth sequence."""

    def __init__(self, nav: torch.nn.Module, seed: int = 0) -> None:
        self.nav = nav
        self.g = torch.Generator().manual_seed(seed)
        self.tpf = nav.tokens_per_frame(H, W)
        self.first, self.vocab = 40, 300  # ordinary BPE ids: above the special tokens, below the tags

    def text(self, n: int) -> torch.Tensor:
        """n random ordinary token ids, (1, n)."""
        return torch.randint(self.first, self.vocab, (1, n), generator=self.g)

    def segment(self) -> tuple[torch.Tensor, torch.Tensor]:
        """One (pose, frame) segment: text, image placeholders, text; and its frame (1, 3, H, W)."""
        pad = torch.full((1, self.tpf), self.nav.image_token_id)
        ids = torch.cat([self.text(4), pad, self.text(2)], dim=1)
        return ids, torch.rand(1, 3, H, W, generator=self.g)


def reference_logits(nav, pieces: list[torch.Tensor], frames: list[torch.Tensor], keep: int) -> torch.Tensor:
    """Logits of the last `keep` tokens from one whole-prompt forward (no cache)."""
    ids = torch.cat(pieces, dim=1)
    with torch.no_grad():
        out = nav(ids, torch.cat(frames) if frames else None)
    return out.logits[0, -keep:]


def filled_memory(nav, s: Script, prefix_tokens: int, segments: int):
    """A memory of a `prefix_tokens` prefix and `segments` random segments; and the pieces and frames it holds."""
    prefix = s.text(prefix_tokens)
    mem = StreamingMemory(nav, max_frames=None)
    mem.reset(prefix)
    pieces, frames = [prefix], []
    for _ in range(segments):
        ids, frame = s.segment()
        mem.append(ids, frame)
        pieces.append(ids)
        frames.append(frame)
    return mem, pieces, frames


def test_tokens_per_frame_is_several(nav) -> None:
    assert nav.tokens_per_frame(H, W) >= 2


def test_streaming_matches_full_forward_over_20_frames(nav) -> None:
    s = Script(nav, seed=1)
    prefix = s.text(9)
    mem = StreamingMemory(nav, max_frames=None)
    mem.reset(prefix)
    pieces, frames = [prefix], []
    query = s.text(5)
    for i in range(20):
        ids, frame = s.segment()
        mem.append(ids, frame)
        pieces.append(ids)
        frames.append(frame)
        if i in (0, 6, 19):
            got = mem.query_logits(query)
            want = reference_logits(nav, [*pieces, query], frames, keep=query.shape[1])
            assert got.shape == want.shape
            assert torch.allclose(got, want, atol=1e-4, rtol=0), float((got - want).abs().max())
    assert mem.num_frames == 20
    assert mem.context_tokens == sum(p.shape[1] for p in pieces)
    assert mem.cache.get_seq_length() == mem.context_tokens
    # the memory's own no-cache recompute agrees too
    assert torch.allclose(mem.recompute_logits(query), mem.query_logits(query), atol=1e-4, rtol=0)


def test_decide_is_greedy_generation_and_crops_back(nav) -> None:
    s = Script(nav, seed=2)
    mem, pieces, frames = filled_memory(nav, s, 6, 5)
    query = s.text(4)
    memory_len = mem.context_tokens
    decision = mem.decide(query, max_new_tokens=6)
    assert mem.cache.get_seq_length() == memory_len
    # independent greedy loop: a full forward per generated token
    answer: list[int] = []
    for step in range(6):
        tail = torch.tensor([answer], dtype=torch.long).reshape(1, -1)
        logits = reference_logits(nav, [*pieces, query, tail], frames, keep=1)[-1]
        assert torch.allclose(decision.logits[step], logits, atol=1e-4, rtol=0)
        answer.append(int(logits.argmax()))
    assert decision.token_ids == answer
    # the cropped memory answers the same way again, and keeps streaming correctly
    assert mem.decide(query, max_new_tokens=6).token_ids == answer
    ids, frame = s.segment()
    mem.append(ids, frame)
    got = mem.query_logits(query)
    want = reference_logits(nav, [*pieces, ids, query], [*frames, frame], keep=query.shape[1])
    assert torch.allclose(got, want, atol=1e-4, rtol=0)


def test_score_is_the_teacher_forced_log_probability_and_leaves_the_memory(nav) -> None:
    s = Script(nav, seed=3)
    mem, pieces, frames = filled_memory(nav, s, 5, 3)
    query = s.text(4)
    memory_len = mem.context_tokens
    candidates = [[50, 90, 110], [70], [50, 90, 120, 60]]  # ordinary ids (see Script)
    got = mem.score(query, candidates)
    assert mem.cache.get_seq_length() == memory_len
    for cand, value in zip(candidates, got):
        # independent: one full forward over memory + query + the candidate, log-softmax per position
        tail = torch.tensor([cand], dtype=torch.long)
        logits = reference_logits(nav, [*pieces, query, tail], frames, keep=len(cand) + 1)[:-1]
        want = float(torch.log_softmax(logits.float(), -1)[torch.arange(len(cand)), torch.tensor(cand)].sum())
        assert value == pytest.approx(want, abs=1e-3)
    assert mem.score(query, candidates) == pytest.approx(got, abs=1e-5)  # the memory is as it was
    with pytest.raises(NavmemError, match="at least one continuation"):
        mem.score(query, [])


def test_stop_token_ends_the_answer(nav) -> None:
    s = Script(nav, seed=4)
    mem = StreamingMemory(nav, max_frames=None)
    mem.reset(s.text(5))
    ids, frame = s.segment()
    mem.append(ids, frame)
    query = s.text(3)
    first = mem.decide(query, max_new_tokens=5).token_ids[0]
    stopped = StreamingMemory(nav, max_frames=None, stop_token_ids=(first,))
    stopped.load(mem.prefix, mem.segments)  # the same memory, from the first one's embedded pieces
    assert stopped.decide(query, max_new_tokens=5).token_ids == [first]


def test_eviction_keeps_recent_frames_and_matches_full_forward(nav) -> None:
    s = Script(nav, seed=5)
    prefix = s.text(7)
    mem = StreamingMemory(nav, max_frames=8, evict_chunk=3)
    mem.reset(prefix)
    segs = [s.segment() for _ in range(13)]
    counts = []
    for ids, frame in segs:
        mem.append(ids, frame)
        counts.append(mem.num_frames)
    # 1..8, then the 9th append drops the memory to 8-3=5 frames; it grows to 8; the 13th drops it to 5
    assert counts == [1, 2, 3, 4, 5, 6, 7, 8, 5, 6, 7, 8, 5]
    assert mem.evicted_frames == 8
    assert mem.rebuilds == 2
    kept = segs[-5:]
    query = s.text(4)
    got = mem.query_logits(query)
    want = reference_logits(nav, [prefix, *[i for i, _ in kept], query], [f for _, f in kept], keep=4)
    assert torch.allclose(got, want, atol=1e-4, rtol=0)


def test_set_prefix_rebuilds_with_the_frames(nav) -> None:
    s = Script(nav, seed=6)
    mem = StreamingMemory(nav, max_frames=None)
    mem.reset(s.text(5))
    segs = [s.segment() for _ in range(3)]
    for ids, frame in segs:
        mem.append(ids, frame)
    new_prefix = s.text(11)
    mem.set_prefix(new_prefix)
    query = s.text(3)
    want = reference_logits(nav, [new_prefix, *[i for i, _ in segs], query], [f for _, f in segs], keep=3)
    assert torch.allclose(mem.query_logits(query), want, atol=1e-4, rtol=0)


def test_bad_use_is_a_clear_error(nav) -> None:
    mem = StreamingMemory(nav, max_frames=4)
    with pytest.raises(NavmemError, match="reset"):
        mem.decide(torch.tensor([[1, 2]]))
    with pytest.raises(NavmemError, match="max_frames"):
        StreamingMemory(nav, max_frames=0)
    with pytest.raises(NavmemError, match="evict_chunk"):
        StreamingMemory(nav, max_frames=4, evict_chunk=9)
    mem.reset(torch.tensor([[1, 2, 3]]))
    with pytest.raises(NavmemError, match="max_new_tokens"):
        mem.decide(torch.tensor([[1]]), max_new_tokens=0)


def test_growable_layer_equals_concatenation_and_crops() -> None:
    g = torch.Generator().manual_seed(0)
    layer = GrowableLayer()
    chunks = [torch.randn(1, 2, n, 8, generator=g) for n in (5, 300, 1, 1, 400)]  # grows the buffer three times
    for i, c in enumerate(chunks):
        keys, values = layer.update(c, -c)
        want = torch.cat(chunks[: i + 1], dim=-2)
        assert torch.equal(keys, want) and torch.equal(values, -want)
    assert layer.get_seq_length() == 707
    assert layer.nbytes() == 2 * 707 * 2 * 8 * 4
    layer.crop(-42)
    assert layer.get_seq_length() == 665
    keys, _ = layer.update(chunks[0], chunks[0])
    assert torch.equal(keys, torch.cat([torch.cat(chunks, dim=-2)[..., :665, :], chunks[0]], dim=-2))
    cache = new_cache(3)
    assert len(cache.layers) == 3 and all(isinstance(x, GrowableLayer) for x in cache.layers)
    assert cache.get_seq_length() == 0



def test_decoding_never_emits_visual_placeholders() -> None:
    """A model that prefers <|image_pad|> still answers: placeholders are skipped, not fed back."""
    from navmem.policies.astra.prompt import prompt_prefix_ids, query_suffix_ids
    from navmem.policies.astra.tiny import tiny_tokenizer

    nav = tiny_navigator(rate=4, seed=0).eval()
    tok = tiny_tokenizer()
    mem = StreamingMemory(nav, max_frames=None)
    mem.reset(torch.tensor([prompt_prefix_ids(tok, "find a chair")]))
    query = torch.tensor([query_suffix_ids(tok)])
    first = mem.decide(query, max_new_tokens=1)
    best = first.token_ids[0]
    assert first.logits[0, best] > 0  # so doubling its row makes <|image_pad|> the raw favourite
    with torch.no_grad():
        nav.vlm.lm_head.weight[nav.image_token_id] = 2 * nav.vlm.lm_head.weight[best]
    again = mem.decide(query, max_new_tokens=4)
    assert int(torch.argmax(again.logits[0])) == nav.image_token_id  # the raw model wants a placeholder
    assert again.token_ids[0] == best and not set(again.token_ids) & set(mem.banned_token_ids)
