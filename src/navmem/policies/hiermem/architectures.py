"""The published LLaVA-OneVision-Qwen2-0.5B and -7B architectures, built on the meta device (no weights).

The numbers are those of the `llava-hf/llava-onevision-qwen2-{0.5b,7b}-ov-hf` config files: SigLIP
so400m-patch14-384 with its last layer removed (26 layers, 1152 wide, 729 patches a frame, so 196
tokens after the 2×2 pooling), a two-layer GELU projector, and Qwen2-0.5B / Qwen2-7B. LLaVA-Video-7B,
Move-to-Anything's base, has the 7B's architecture. `parameter_counts` splits a model by part: the input to
the hiermem-7b recipe's GPU estimate. Building on the meta device allocates nothing.
"""

from __future__ import annotations

from typing import Any

from navmem.errors import NavmemError

SIGLIP_SO400M = {
    "model_type": "siglip_vision_model",
    "hidden_size": 1152,
    "intermediate_size": 4304,
    "num_hidden_layers": 26,
    "num_attention_heads": 16,
    "image_size": 384,
    "patch_size": 14,
    "layer_norm_eps": 1e-6,
    "hidden_act": "gelu_pytorch_tanh",
    "vision_use_head": False,
}

QWEN2 = {
    "0.5b": {
        "hidden_size": 896,
        "intermediate_size": 4864,
        "num_hidden_layers": 24,
        "num_attention_heads": 14,
        "num_key_value_heads": 2,
        "vocab_size": 152000,
        "tie_word_embeddings": True,
    },
    "7b": {
        "hidden_size": 3584,
        "intermediate_size": 18944,
        "num_hidden_layers": 28,
        "num_attention_heads": 28,
        "num_key_value_heads": 4,
        "vocab_size": 152128,
        "tie_word_embeddings": False,
    },
}
SIZES = tuple(QWEN2)


def published_llava_config(size: str) -> Any:
    """The `LlavaOnevisionConfig` of LLaVA-OneVision-Qwen2-`size` ("0.5b" or "7b")."""
    from transformers import LlavaOnevisionConfig

    if size not in QWEN2:
        raise NavmemError(f"unknown LLaVA-OneVision size {size!r}; choose one of {', '.join(SIZES)}")
    text = {
        "model_type": "qwen2",
        "max_position_embeddings": 32768,
        "rms_norm_eps": 1e-6,
        "rope_parameters": {"rope_type": "default", "rope_theta": 1_000_000.0},
        "bos_token_id": 151643,
        "eos_token_id": 151645,
        **QWEN2[size],
    }
    return LlavaOnevisionConfig(
        vision_config=dict(SIGLIP_SO400M),
        text_config=text,
        image_token_index=151646,
        video_token_index=151647,
        vision_feature_layer=-1,
        vision_feature_select_strategy="full",
        vision_aspect_ratio="anyres_max_9",
        tie_word_embeddings=bool(QWEN2[size]["tie_word_embeddings"]),
    )


def build_on_meta(size: str, hiermem: Any = None) -> Any:
    """The stock model of `size` on the meta device, or — given a HierMemConfig — the whole policy's modules.

    With a config, returns `(llava, extra)`: `extra` the memory modules' parameter count for it.
    """
    import torch
    from transformers import LlavaOnevisionForConditionalGeneration

    config = published_llava_config(size)
    with torch.device("meta"):
        model = LlavaOnevisionForConditionalGeneration(config)
    if hiermem is None:
        return model
    d = int(config.text_config.hidden_size)
    extra = 0
    if hiermem.aggregator == "mean_mlp" and hiermem.num_slots:
        extra += 2 * (d * d + d)
    if hiermem.temporal_embedding:
        extra += hiermem.time_table_size * d
    if hiermem.segment_embedding:
        extra += 2 * d
    return model, extra


def parameter_counts(model: Any) -> dict[str, int]:
    """Parameters of a LLaVA-OneVision model by part (shared tensors counted once), and the total."""
    inner = model.model
    parts = {
        "vision_tower": inner.vision_tower,
        "projector": inner.multi_modal_projector,
        "language_model": inner.language_model,
        "lm_head": model.lm_head,
    }
    seen: set[int] = set()
    counts: dict[str, int] = {}
    for name, module in parts.items():
        n = 0
        for p in module.parameters():
            if id(p) not in seen:
                seen.add(id(p))
                n += p.numel()
        counts[name] = n
    counts["projector"] += inner.image_newline.numel()
    counts["total"] = sum(counts.values())
    return counts


def describe(size: str) -> str:
    """One line per part with its parameter count, for the CLI and the GPU estimate."""
    counts = parameter_counts(build_on_meta(size))
    body = ", ".join(f"{k} {v / 1e6:.1f}M" for k, v in counts.items() if k != "total")
    return f"LLaVA-OneVision-Qwen2-{size}: {counts['total'] / 1e9:.3f}B parameters ({body})"
