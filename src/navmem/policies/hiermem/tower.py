"""A pretrained SigLIP tower for the hierarchical-memory policy, by path: its config, normalisation and weights.

Move-to-Anything freezes LLaVA-Video's pretrained SigLIP. Here the tower is a directory that
``navmem train vision-cpu --set policy.kind=siglip`` writes (RUN/backbone), or any stock Hugging Face
`SiglipVisionModel` directory: config.json, model.safetensors, and the normalisation in backbone.json
or preprocessor_config.json. `read_tower` checks it is one (a DINOv3 directory, a directory that is no
model: each refused in one line, by `navmem.policies.backbone_ref`; truncated weights when they are
read) and gives what the tiny LLaVA-OneVision is built from: the tower's own `SiglipVisionConfig`, its mean/std and the sha256 of its weights.
`load_tower_weights` puts the weights into ``llava.model.vision_tower`` strictly — every tensor present
and none left over — since LLaVA-OneVision would otherwise keep random values for what is missing.

SigLIP's position embeddings are learned at its ``image_size`` and LLaVA-OneVision does not
interpolate them, so the policy's frames must be exactly that size (`check_frame_size`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError

SIGLIP_TYPE = "siglip_vision_model"


@dataclass(frozen=True)
class SiglipTower:
    """What the policy needs of a tower directory, read without loading its weights."""

    path: Path  # absolute
    vision_config: dict[str, Any]  # the tower's SiglipVisionConfig.to_dict()
    image_size: int
    patch_size: int
    image_mean: tuple[float, ...]
    image_std: tuple[float, ...]
    sha256: str  # of model.safetensors


def read_tower(directory: str | Path) -> SiglipTower:
    """The SigLIP tower at `directory`; NavmemError in one line for anything that is not one
    (`navmem.policies.backbone_ref.backbone_info`: not a model directory, another family, no weights)."""
    from transformers import SiglipVisionConfig

    from navmem.policies.backbone_ref import KEY, backbone_info

    path = Path(directory).expanduser().absolute()
    info = backbone_info(path, (SIGLIP_TYPE,), "the hiermem policy takes a SigLIP vision tower")
    try:
        config = SiglipVisionConfig.from_pretrained(str(path), local_files_only=True)
    except (OSError, ValueError, TypeError) as exc:
        raise NavmemError(f"{KEY} {path}: config.json is not a SigLIP tower's ({exc})") from None
    from navmem.policies.backbone import load_normalisation

    mean, std = load_normalisation(path, SIGLIP_TYPE)  # backbone.json, else the image processor, else 0.5 / 0.5
    return SiglipTower(path=path, vision_config=config.to_dict(), image_size=int(config.image_size),
                       patch_size=int(config.patch_size), image_mean=mean, image_std=std, sha256=info["sha256"])


def check_frame_size(tower: SiglipTower, image_size: int) -> None:
    """Refuse frames of another size than the tower's: SigLIP's learned positions fix it."""
    if int(image_size) != tower.image_size:
        raise NavmemError(f"policy.image_size {image_size} does not fit the SigLIP tower {tower.path}: its learned "
                          f"positions are for {tower.image_size} px frames and LLaVA-OneVision does not interpolate "
                          f"them; set policy.image_size={tower.image_size}")


def load_tower_weights(vision_tower: Any, tower: SiglipTower) -> None:
    """Copy the tower's weights into LLaVA-OneVision's `vision_tower` (a `SiglipVisionModel`), strictly.

    A tensor missing, left over or of another shape is refused by name.
    """
    import torch
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    from navmem.policies.weights import check_tensors_fit

    weights = tower.path / "model.safetensors"
    try:
        saved = load_file(str(weights))
    except (SafetensorError, OSError) as exc:
        raise NavmemError(f"{weights}: unreadable tower weights ({type(exc).__name__}: {exc})") from None
    own = vision_tower.state_dict()
    # LLaVA-OneVision's tower and a saved SiglipVisionModel may each name tensors with or without the
    # model's "vision_model." prefix: read the file's names in the tower's spelling
    prefix = "vision_model."
    own_prefixed = any(k.startswith(prefix) for k in own)
    saved = {(prefix if own_prefixed else "") + k.removeprefix(prefix): v for k, v in saved.items()}
    check_tensors_fit(weights, saved, own, "the SigLIP tower its config.json describes")
    with torch.no_grad():
        vision_tower.load_state_dict(saved, strict=True)


def check_tower_sha256(tower: SiglipTower, recorded: str) -> None:
    """Refuse a tower whose weights are not the ones a run recorded (`recorded` "" records nothing yet)."""
    from navmem.policies.backbone_ref import check_sha

    check_sha(tower.path, recorded, tower.sha256)  # read_tower hashed them already
