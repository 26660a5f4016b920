"""AstraNav-Memory's real-size parts as configurations: Qwen2.5-VL-3B and DINOv3-ViT-B/16, built with random weights.

No weights can be downloaded here, so real-size work (the GPU benchmark, the `astra-3b` recipe's
hardware estimate) builds the published architectures from these configurations (the numbers of
the released `config.json` files) with random weights, on any device, the meta device included.
"""

from __future__ import annotations

from typing import Any

QWEN25_VL_3B_TEXT = {
    "hidden_size": 2048, "intermediate_size": 11008, "num_hidden_layers": 36, "num_attention_heads": 16,
    "num_key_value_heads": 2, "vocab_size": 151936, "max_position_embeddings": 128000, "rms_norm_eps": 1e-6,
    "rope_parameters": {"rope_type": "default", "rope_theta": 1_000_000.0, "mrope_section": [16, 24, 24]},
}  # fmt: skip
QWEN25_VL_3B_VISION = {
    "depth": 32, "hidden_size": 1280, "intermediate_size": 3420, "num_heads": 16, "out_hidden_size": 2048,
    "patch_size": 14, "spatial_merge_size": 2, "temporal_patch_size": 2, "window_size": 112,
    "fullatt_block_indexes": [7, 15, 23, 31], "tokens_per_second": 2,
}  # fmt: skip
DINOV3_VITB16 = {
    "hidden_size": 768, "intermediate_size": 3072, "num_hidden_layers": 12, "num_attention_heads": 12,
    "patch_size": 16, "num_register_tokens": 4, "layerscale_value": 1e-5, "image_size": 224,
}  # fmt: skip


def real_size_navigator(rate: int, device: Any = "cpu", dtype: Any = None, frame_size: tuple[int, int] | None = None) -> Any:
    """A `QwenNavigator` of AstraNav-Memory's size (3.9B parameters) with random weights; device "meta" allocates nothing."""
    import torch
    from transformers import DINOv3ViTConfig, Qwen2_5_VLConfig, Qwen2_5_VLForConditionalGeneration

    from navmem.policies.astra.configuration import AstraConfig
    from navmem.policies.astra.modeling import QwenNavigator
    from navmem.policies.backbone import VisionBackbone

    dtype = torch.bfloat16 if dtype is None else dtype
    config = Qwen2_5_VLConfig(text_config=QWEN25_VL_3B_TEXT, vision_config=QWEN25_VL_3B_VISION, tie_word_embeddings=True)
    torch.manual_seed(0)
    with torch.device(device):
        vlm = Qwen2_5_VLForConditionalGeneration._from_config(config, dtype=dtype)
        backbone = VisionBackbone.from_config(DINOv3ViTConfig(**DINOV3_VITB16), seed=1)
    backbone.to(device=device, dtype=dtype)
    return QwenNavigator.build(vlm, backbone, AstraConfig(rate=rate, frame_size=frame_size), seed=2).to(device)


def parameter_counts(navigator: Any) -> dict[str, int]:
    """Parameters by part (tied weights counted once, in the part that owns them) and in total."""
    parts = {"backbone": navigator.backbone, "compressor": navigator.compressor, "qwen_vision": navigator.vlm.model.visual,
             "language_model": navigator.vlm.model.language_model}
    seen: set[int] = set()
    out: dict[str, int] = {}
    for name, module in parts.items():
        params = [] if module is None else [p for p in module.parameters() if id(p) not in seen]
        seen.update(id(p) for p in params)
        out[name] = sum(p.numel() for p in params)
    out["lm_head"] = sum(p.numel() for p in navigator.vlm.lm_head.parameters() if id(p) not in seen)
    out["total"] = sum(p.numel() for p in navigator.parameters())
    return out
