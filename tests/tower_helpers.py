"""Tiny pretrained-tower directories for tests: stock HF model directories as `navmem train vision-cpu` writes them."""

from __future__ import annotations

import json
import types
from pathlib import Path


def write_tower(path: Path, kind: str = "siglip", image_size: int = 32, patch_size: int = 8, hidden: int = 32,
                layers: int = 1, seed: int = 0) -> Path:
    """A random `kind` tower (siglip or dinov3) of the given size written with `export_backbone` at `path`."""
    from navmem.policies.backbone import VisionBackbone
    from navmem.policies.vision.configuration import VisionPretrainConfig
    from navmem.policies.vision.export import export_backbone

    sizes = {"image_size": image_size, "patch_size": patch_size, "hidden_size": hidden,
             "num_hidden_layers": layers, "num_attention_heads": 2, "intermediate_size": 2 * hidden}
    if kind == "siglip":
        from transformers import SiglipVisionConfig

        hf = SiglipVisionConfig(**sizes, vision_use_head=False)
    else:
        from transformers import DINOv3ViTConfig

        hf = DINOv3ViTConfig(**sizes, num_register_tokens=0)
    config = VisionPretrainConfig(kind=kind, **sizes)
    backbone = VisionBackbone.from_config(hf, seed=seed)
    export_backbone(types.SimpleNamespace(config=config, backbone=backbone), path)
    return path


def set_normalisation(path: Path, mean: list[float], std: list[float]) -> None:
    """Give the tower at `path` another mean/std (in backbone.json, which is read first)."""
    meta = json.loads((path / "backbone.json").read_text())
    (path / "backbone.json").write_text(json.dumps({**meta, "image_mean": mean, "image_std": std}))
