"""The published LLaVA-OneVision-Qwen2-0.5B / -7B shapes on the meta device, counted against a formula."""

from __future__ import annotations

import pytest

from navmem.errors import NavmemError
from navmem.policies.hiermem.architectures import QWEN2, SIGLIP_SO400M, build_on_meta, describe, parameter_counts
from navmem.policies.hiermem.configuration import HierMemConfig


def _expected(size: str) -> dict[str, int]:
    """Parameter counts from the architecture's numbers alone (no model built)."""
    v = SIGLIP_SO400M
    h, i, n = v["hidden_size"], v["intermediate_size"], v["num_hidden_layers"]
    patches = (v["image_size"] // v["patch_size"]) ** 2
    layer = 4 * (h * h + h) + (h * i + i) + (i * h + h) + 2 * 2 * h  # q k v o, fc1, fc2, two layer norms
    tower = 3 * v["patch_size"] ** 2 * h + h + patches * h + n * layer + 2 * h  # patch conv, positions, post-LN
    t = QWEN2[size]
    d, f, L, heads, kv, vocab = (t["hidden_size"], t["intermediate_size"], t["num_hidden_layers"],
                                 t["num_attention_heads"], t["num_key_value_heads"], t["vocab_size"])  # fmt: skip
    kv_dim = kv * d // heads
    attn = (d * d + d) + 2 * (d * kv_dim + kv_dim) + d * d  # q, k, v with bias; o without
    lm = vocab * d + L * (attn + 3 * d * f + 2 * d) + d
    head = 0 if t["tie_word_embeddings"] else vocab * d
    projector = (h * d + d) + (d * d + d) + d  # two linears and the image newline
    return {"vision_tower": tower, "projector": projector, "language_model": lm, "lm_head": head,
            "total": tower + projector + lm + head}  # fmt: skip


@pytest.mark.parametrize("size", ["0.5b", "7b"])
def test_published_architectures_build_on_meta_with_known_counts(size: str) -> None:
    model = build_on_meta(size)
    assert next(model.parameters()).device.type == "meta"
    counts = parameter_counts(model)
    assert counts == _expected(size)
    # the published totals: 0.89B and 8.03B
    assert round(counts["total"] / 1e9, 2) == {"0.5b": 0.89, "7b": 8.03}[size]
    assert describe(size).startswith(f"LLaVA-OneVision-Qwen2-{size}: ")


def test_memory_modules_are_counted_and_unknown_sizes_refused() -> None:
    _, extra = build_on_meta("0.5b", HierMemConfig())
    d = 896
    assert extra == 2 * (d * d + d) + (8 + 1 + 1568) * d + 2 * d
    with pytest.raises(NavmemError, match="unknown LLaVA-OneVision size '13b'"):
        build_on_meta("13b")
