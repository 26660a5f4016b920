"""What a vision pretraining run builds: the tower (which stock architecture, at which size) and its objective.

Two stock Hugging Face towers, the ones the two policies freeze:

* ``dinov3``: `transformers.DINOv3ViTModel`, AstraNav-Memory's backbone (a CLS token and
  ``num_register_tokens`` registers before the patches, RoPE positions);
* ``siglip``: `transformers.SiglipVisionModel`, LLaVA-OneVision's tower, which Move-to-Anything
  freezes (learned absolute positions at ``image_size``, no pooling head).

The objective is three supervised losses the simulator labels for free, each through a linear head
on the tower's patch features: per-patch soft category cross-entropy (the target is the patch's
category histogram), per-patch L1 on the log of the patch's mean depth, and "this category covers at
least ``inview_threshold`` of the frame" binary cross-entropy on the mean-pooled patch features.
Their weights are settings, so an ablation is one ``--set`` away.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from navmem.errors import NavmemError

TOWER_KINDS: tuple[str, ...] = ("dinov3", "siglip")
# normalisation each tower is trained with: the families' published statistics, so that a navmem
# tower and a downloaded one take frames the same way
TOWER_NORMALISATION: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "dinov3": ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225)),
    "siglip": ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5)),
}

# Each kind's frames and patch when none are set (docs/results.md, "Vision backbone probes"). DINOv3
# trains at half of astra-cpu's 400 x 352, 4x cheaper a step, and its RoPE positions carry it to the
# full size (the probes pass at both). SigLIP's learned positions fix one square size, which is then
# hiermem-cpu's frame size: 96 px, whose ~300,000 frames still fit in memory (192 px would not).
TOWER_GEOMETRY: dict[str, dict[str, int]] = {
    "dinov3": {"image_height": 208, "image_size": 176, "patch_size": 16},
    "siglip": {"image_height": 0, "image_size": 96, "patch_size": 8},
}


@dataclass(frozen=True)
class VisionPretrainConfig:
    """The tower's architecture and size, and the weights of the pretraining losses."""

    kind: Literal["dinov3", "siglip"] = "dinov3"
    # None: the kind's (TOWER_GEOMETRY); a width set alone means square frames
    image_size: int | None = None  # width of the frames the tower trains on (recorded in preprocessor_config.json)
    image_height: int | None = None  # their height; 0: square (SigLIP's learned positions are square)
    patch_size: int | None = None
    hidden_size: int = 128
    num_hidden_layers: int = 4
    num_attention_heads: int = 4
    intermediate_size: int = 512
    num_register_tokens: int = 0  # dinov3 only (the published ViT-B/16 has 4; the tiny one needs none)
    num_categories: int = 56  # the vision pipeline's category vocabulary, "<none>" included
    category_weight: float = 1.0
    depth_weight: float = 3.0  # three times the others': depth AbsRel 0.177 -> 0.162 for DINOv3 (docs/log.md)
    inview_weight: float = 1.0
    inview_threshold: float = 0.01  # share of the frame a category must cover to count as in view
    min_depth: float = 0.05  # metres: depth is clamped here before its log (the near plane, "nothing hit")
    flip: bool = True  # horizontal-flip augmentation of training batches (labels flipped alike)
    # siglip only: its learned position table starts as "random" (transformers' init) or as fixed 2-D
    # sine-cosine positions ("sincos", as MAE starts its ViT), which then train on: DINOv3's RoPE knows where
    # a patch is from the first step, a random table must learn it first, and depth depends on the row
    position_init: str = "random"
    init_seed: int = 0  # the tower's and heads' random initialisation

    def __post_init__(self) -> None:
        """Refuse settings the towers cannot take, naming the field (the geometry as `resolved` fills it)."""
        if self.kind not in TOWER_KINDS:
            raise NavmemError(f"policy.kind {self.kind!r} is not a tower kind; choose one of: {', '.join(TOWER_KINDS)}")
        if None in (self.image_size, self.image_height, self.patch_size):
            self.resolved()  # checks the filled-in geometry
            return
        for name in ("image_size", "patch_size", "hidden_size", "num_hidden_layers", "num_attention_heads",
                     "intermediate_size", "num_categories"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise NavmemError(f"policy.{name} must be an integer >= 1, got {value!r}")
        if isinstance(self.image_height, bool) or not isinstance(self.image_height, int) or self.image_height < 0:
            raise NavmemError(f"policy.image_height must be an integer >= 0 (0: square), got {self.image_height!r}")
        for name, side in (("image_size", self.image_size), ("image_height", self.image_height)):
            if side % self.patch_size:
                raise NavmemError(f"policy.{name} {side} is not divisible by policy.patch_size {self.patch_size}")
        if self.kind == "siglip" and self.image_height not in (0, self.image_size):
            raise NavmemError(f"policy.image_height {self.image_height}: a siglip tower learns square position "
                              f"embeddings, so its frames are square (leave image_height at 0)")
        if self.hidden_size % self.num_attention_heads:
            raise NavmemError(f"policy.hidden_size {self.hidden_size} is not divisible by "
                              f"policy.num_attention_heads {self.num_attention_heads}")
        if self.position_init not in ("random", "sincos") or (self.kind != "siglip" and self.position_init != "random"):
            raise NavmemError(f"policy.position_init must be random or sincos (sincos for a siglip tower only), "
                              f"got {self.position_init!r}")
        if self.num_register_tokens < 0 or (self.kind == "siglip" and self.num_register_tokens):
            raise NavmemError(f"policy.num_register_tokens must be >= 0, and 0 for a siglip tower, "
                              f"got {self.num_register_tokens}")
        weights = (self.category_weight, self.depth_weight, self.inview_weight)
        if min(weights) < 0 or sum(weights) <= 0:
            raise NavmemError("policy.category_weight, depth_weight and inview_weight must be >= 0, "
                              "and not all 0")
        if not 0.0 < self.inview_threshold < 1.0:
            raise NavmemError(f"policy.inview_threshold must be in (0, 1), got {self.inview_threshold}")
        if not self.min_depth > 0:
            raise NavmemError(f"policy.min_depth must be > 0, got {self.min_depth}")

    def resolved(self) -> VisionPretrainConfig:
        """This config with the kind's geometry (TOWER_GEOMETRY) where none is set; a width set alone
        means square frames. What a run records and trains (the recipe resolves it before hashing)."""
        from dataclasses import replace

        geometry = TOWER_GEOMETRY[self.kind]
        height = self.image_height
        if height is None:
            height = geometry["image_height"] if self.image_size is None else 0
        width = geometry["image_size"] if self.image_size is None else self.image_size
        patch = geometry["patch_size"] if self.patch_size is None else self.patch_size
        return replace(self, image_size=width, image_height=height, patch_size=patch)

    def _geometry(self) -> VisionPretrainConfig:
        """This config when its geometry is set (a resolved one: what runs train with), else `resolved()`."""
        return self if None not in (self.image_size, self.image_height, self.patch_size) else self.resolved()

    @property
    def frame_size(self) -> tuple[int, int]:
        """(height, width) of the frames the tower trains on."""
        c = self._geometry()
        return (int(c.image_height or c.image_size), int(c.image_size))  # type: ignore[arg-type]

    @property
    def grid(self) -> tuple[int, int]:
        """Patches down and across a frame."""
        height, width = self.frame_size
        patch = int(self._geometry().patch_size)  # type: ignore[arg-type]
        return height // patch, width // patch


def tower_config(config: VisionPretrainConfig) -> object:
    """The stock transformers config of the tower `config` describes."""
    import transformers as tf

    common = dict(hidden_size=config.hidden_size, num_hidden_layers=config.num_hidden_layers,
                  num_attention_heads=config.num_attention_heads, intermediate_size=config.intermediate_size,
                  patch_size=config.patch_size, image_size=config.image_size)
    if config.kind == "dinov3":
        return tf.DINOv3ViTConfig(num_register_tokens=config.num_register_tokens, **common)
    return tf.SiglipVisionConfig(vision_use_head=False, **common)
