"""The vision tower an astra navigator runs on: its base's own, or a pretrained DINOv3 by directory.

``policy.backbone`` (`AstraTrainConfig.backbone`) names it:

- ``""``: the base's own tower: the random tiny DINOv3 of `navmem.policies.astra.tiny` for
  ``base="tiny"``, AstraNav-Memory's DINOv3-ViT-B/16 (`DEFAULT_BACKBONE_ID`, a hub id) for ``base="stock"``;
- a local directory: that tower, with either base (a ``navmem train vision-cpu`` run's RUN/backbone, or
  any stock Hugging Face DINOv3 directory); its weights' sha256 is recorded as ``backbone_sha256``, and a
  navigator whose recorded sha256 differs from the directory's is refused, so a checkpoint never runs on
  another tower than the one it was trained on;
- for ``base="stock"``, any other value is a hub id, as before.

The compression tokenizer cuts the backbone's grid in 16-pixel patches (`BACKBONE_PATCH`: DINOv3's,
tiny and stock alike), so a tower of another patch, or of another family than DINOv3 (DINOv2 also
for the stock base, as `VisionBackbone` reads it), is refused in one line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from navmem.errors import NavmemError
from navmem.policies.astra.configuration import DEFAULT_BACKBONE_ID

BACKBONE_PATCH = 16  # DINOv3's patch, tiny and stock alike: the compressor's geometry
DINOV3 = "dinov3_vit"
# the towers each base runs on: the tiny base is built for DINOv3; the stock one reads DINOv2 too
BASES_TOWERS = {"tiny": (DINOV3,), "stock": (DINOV3, "dinov2", "dinov2_with_registers")}


def tower_directory(base: str, backbone: str) -> Path | None:
    """The tower directory `backbone` names, or None where the base's own tower (or, stock, a hub id) is meant."""
    if not backbone:
        return None
    if base == "tiny" and backbone == DEFAULT_BACKBONE_ID:
        # Runs and checkpoints of the tiny base made before towers could be given by path recorded the
        # stock hub id here, unused: the tiny base always ran on its random tiny DINOv3, and still does.
        return None
    path = Path(backbone)
    if path.is_dir():
        return path
    if base == "tiny" or path.is_absolute() or backbone.startswith((".", "~")) or path.exists():
        raise NavmemError(f"policy.backbone {backbone}: no such directory (a vision tower directory, e.g. a "
                          "navmem train vision-cpu run's RUN/backbone; or policy.backbone= for the base's own tower)")
    return None  # base="stock": a hub id


def stock_source(backbone: str) -> str:
    """What the stock base loads its tower from: the value given, or AstraNav-Memory's DINOv3 when empty."""
    return backbone or DEFAULT_BACKBONE_ID


def check_tower(directory: str | Path, base: str, sha256: str = "") -> dict[str, Any]:
    """The tower directory's description (`navmem.policies.backbone_ref.backbone_info`: model_type, patch_size,
    hidden_size, sha256), refused in one line unless it is a tower this base runs on (family, patch 16) and,
    when `sha256` is given, holds exactly those weights."""
    from navmem.policies.backbone_ref import backbone_info, check_sha

    families = BASES_TOWERS[base]
    info = backbone_info(directory, families, f"the astra navigator ({base} base) takes a DINOv3 tower, as "
                                              "AstraNav-Memory's; make one with navmem train vision-cpu")
    if info["patch_size"] != BACKBONE_PATCH:
        raise NavmemError(f"policy.backbone {directory}: a tower of {info['patch_size']}-pixel patches, but the astra "
                          f"compressor cuts {BACKBONE_PATCH}-pixel ones (DINOv3's); train one with "
                          "--set policy.patch_size=16")
    check_sha(directory, sha256, info["sha256"])
    return info
