"""The tower of a vision run as a stock Hugging Face model directory, written atomically.

`export_backbone(pretrainer, target)` writes, as one directory that appears whole or not at all:

    config.json               the stock transformers config (DINOv3ViTConfig or SiglipVisionConfig)
    model.safetensors         the tower's weights (`save_pretrained`), no head of the pretraining
    preprocessor_config.json  the stock image processor of the family at the trained size, mean and std
    backbone.json             the same normalisation as `VisionBackbone` reads it first
    navmem.json               {"sha256": of model.safetensors, "kind", "image_size", "patch_size", ...}

so that ``transformers.AutoModel.from_pretrained(target)`` loads it with no navmem code, and
`VisionBackbone.from_pretrained(target)` loads it by path, as it loads published weights. The sha256
names the weights: a feature cache or a policy trained on this tower records it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from navmem.errors import NavmemError
from navmem.files import atomic_directory, atomic_write_json
from navmem.policies.vision.configuration import TOWER_NORMALISATION, VisionPretrainConfig

NAVMEM_FILE = "navmem.json"
WEIGHTS_FILE = "model.safetensors"
# the image processor each family publishes its towers with
_PROCESSOR_TYPE = {"dinov3": "DINOv3ViTImageProcessorFast", "siglip": "SiglipImageProcessor"}


def preprocessor_config(config: VisionPretrainConfig, mean: list[float], std: list[float]) -> dict[str, Any]:
    """The stock preprocessor_config.json of the tower: resize to the trained size, rescale to [0, 1], normalise."""
    return {
        "image_processor_type": _PROCESSOR_TYPE[config.kind],
        "do_resize": True, "size": {"height": config.frame_size[0], "width": config.frame_size[1]},
        "resample": 2 if config.kind == "dinov3" else 3,  # bilinear (DINOv3's), bicubic (SigLIP's)
        "do_rescale": True, "rescale_factor": 1 / 255,
        "do_normalize": True, "image_mean": mean, "image_std": std,
        "do_convert_rgb": True,
    }


def weights_sha256(directory: str | Path) -> str:
    """sha256 of a backbone directory's model.safetensors (its content hash)."""
    import hashlib

    path = Path(directory) / WEIGHTS_FILE
    if not path.is_file():
        raise NavmemError(f"{directory}: no {WEIGHTS_FILE}, so not a backbone directory")
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def export_backbone(pretrainer: Any, target: str | Path, step: int | None = None) -> dict[str, Any]:
    """Write `pretrainer`'s tower as a stock HF model directory at `target` (replacing one there, in one
    rename); returns what navmem.json records."""
    target = Path(target)
    config: VisionPretrainConfig = pretrainer.config
    backbone = pretrainer.backbone
    # the published constants, not the float32 buffers' round-off (0.48500001...)
    mean, std = (list(v) for v in TOWER_NORMALISATION[config.kind])
    from transformers.utils import logging as hf_logging

    bar = hf_logging.is_progress_bar_enabled()
    hf_logging.disable_progress_bar()  # a bar per checkpoint would interleave with the training bar
    try:
        with atomic_directory(target, replace=True) as tmp:
            backbone.save_pretrained(tmp)  # config.json, model.safetensors, backbone.json
            atomic_write_json(tmp / "backbone.json", {"image_mean": mean, "image_std": std,
                                                      "micro_batch": 16})  # navmem's default, not training's
            atomic_write_json(tmp / "preprocessor_config.json", preprocessor_config(config, mean, std))
            record = {"sha256": weights_sha256(tmp), "kind": config.kind, "model_type": backbone.model_type,
                      "image_size": config.image_size, "frame_size": list(config.frame_size),
                      "patch_size": config.patch_size,
                      "hidden_size": config.hidden_size, "image_mean": mean, "image_std": std, "step": step}
            atomic_write_json(tmp / NAVMEM_FILE, record)
    finally:
        if bar:
            hf_logging.enable_progress_bar()
    return record
