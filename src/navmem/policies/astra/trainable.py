"""`QwenNavigator` behind the training loop's contract (``loss``, ``parameter_groups``, the trainable weights).

`TrainableAstra` builds the compressed-memory navigator from one flat dataclass config (every field
settable with ``--set policy.KEY=VALUE``): the tiny random Qwen2.5-VL and DINOv3 of
`navmem.policies.astra.tiny` (``base="tiny"``, the CPU recipe), or the stock parts named by ``vlm``
and ``backbone`` (``base="stock"``, paths or hub ids: AstraNav-Memory's setting). Either base runs on a
pretrained DINOv3 given by directory (``backbone``, its weights' sha256 in ``backbone_sha256``:
`navmem.policies.astra.tower`). Its loss is the language
model's cross-entropy on the answer tokens of `AstraCollator` batches (the prompt is masked out).
What trains is the navigator's own rule (`QwenNavigator.configure_training`): the compressor always,
the language model per ``lm_training``, Qwen's vision blocks with ``train_vision``, the backbone with
``train_backbone`` (off: AstraNav-Memory's frozen pretrained DINOv3).

A run's saved policy (`RUN/checkpoints/<step>/pretrained_model/`, `navmem.policies.pretrained`)
holds the trainable weights, this config and the tokenizer; loading rebuilds the navigator from
`CONFIG_CLASS` / `TRAINABLE_CLASS` (a tiny base is random from ``init_seed``, a stock one is read
again) and loads them, so `navmem eval --agent astra --checkpoint RUN` evaluates what `navmem train` wrote.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torch import Tensor, nn

from navmem.errors import NavmemError
from navmem.policies.astra.configuration import DEFAULT_RATE, DEFAULT_VLM_ID, LMTraining, parse_enum
from navmem.policies.astra.tower import BACKBONE_PATCH, BASES_TOWERS, check_tower, stock_source, tower_directory
from navmem.policies.weights import load_trainable_safetensors, save_trainable_safetensors

POLICY_NAME = "astra"
BASES = tuple(BASES_TOWERS)


@dataclass(frozen=True)
class AstraTrainConfig:
    """The policy section of an astra recipe: base model, compression, frame size, what trains."""

    base: str = "tiny"  # "tiny" (random init from code) or "stock" (`vlm` below)
    rate: int = DEFAULT_RATE  # compression 1, 4, 16 or 64
    frame_height: int = 400  # every frame's size; 400 x 352 keeps 720 x 640's aspect, 12 tokens at 16x
    frame_width: int = 352
    lm_training: str = "full"  # "full", "lora" or "frozen"
    train_vision: bool = True  # Qwen's vision blocks and merger (random in the tiny base: they must learn)
    # the backbone too: AstraNav-Memory's DINOv3 is pretrained and frozen; the tiny base's is random, and frozen
    # it hands the compressor 32 random projections of each patch (hiermem-cpu trains its tower likewise)
    train_backbone: bool = False
    # the answer's kind word ("next" frontier / "target") weighs this many tokens in the loss: one
    # token of ~25 decides what the agent does, and a small model long answers "frontier" regardless
    kind_weight: float = 1.0
    init_seed: int = 0  # the tiny base's random weights
    vlm: str = DEFAULT_VLM_ID  # base="stock"
    # the vision tower: "" the base's own (tiny: random; stock: DINOv3-ViT-B/16), or a DINOv3 directory
    # (either base; stock also takes a hub id): `navmem.policies.astra.tower`
    backbone: str = ""
    backbone_sha256: str = ""  # of that directory's weights, recorded before training; another tower is refused
    # the tiny language model
    hidden_size: int = 64
    intermediate_size: int = 128
    num_hidden_layers: int = 2
    num_attention_heads: int = 4
    num_key_value_heads: int = 2
    max_position_embeddings: int = 8192

    def __post_init__(self) -> None:
        from navmem.policies.astra.configuration import check_rate

        if self.base not in BASES:
            raise NavmemError(f"policy.base must be one of {', '.join(BASES)}, got {self.base!r}")
        check_rate(self.rate)
        parse_enum(LMTraining, self.lm_training, "policy.lm_training")
        if not (self.kind_weight > 0 and self.kind_weight < 1e6):
            raise NavmemError(f"policy.kind_weight must be a positive number, got {self.kind_weight}")
        for name in ("frame_height", "frame_width"):
            value = getattr(self, name)
            if not 16 <= value <= 4096:
                raise NavmemError(f"policy.{name} must lie in 16..4096 pixels, got {value}")
            if self.rate != 1 and value % BACKBONE_PATCH:
                raise NavmemError(f"policy.{name} {value} does not fit the backbone's {BACKBONE_PATCH}-pixel patch "
                                  f"(use a multiple of {BACKBONE_PATCH}, e.g. {value // BACKBONE_PATCH * BACKBONE_PATCH})")

    @property
    def frame_size(self) -> tuple[int, int]:
        """(height, width) of every frame."""
        return (self.frame_height, self.frame_width)


def build_navigator(config: AstraTrainConfig) -> Any:
    """The `QwenNavigator` a config describes, with its tokenizer attached."""
    from navmem.policies.astra.configuration import AstraConfig, BaseWeights
    from navmem.policies.astra.modeling import QwenNavigator
    from navmem.policies.astra.tiny import TinyShape, tiny_navigator

    directory = tower_directory(config.base, config.backbone)
    backbone = None
    if directory is not None:
        from navmem.policies.backbone import VisionBackbone

        check_tower(directory, config.base, config.backbone_sha256)
        backbone = VisionBackbone.from_pretrained(directory)
    if config.base == "tiny":
        shape = TinyShape(config.hidden_size, config.intermediate_size, config.num_hidden_layers,
                          config.num_attention_heads, config.num_key_value_heads, config.max_position_embeddings)
        source = {} if backbone is None else {"backbone": backbone, "backbone_source": str(directory)}
        navigator = tiny_navigator(rate=config.rate, seed=config.init_seed, lm_training=config.lm_training,
                                   frame_size=config.frame_size, shape=shape, **source)
    else:
        from navmem.policies.astra.processing import NavProcessor

        tower = str(directory) if directory is not None else stock_source(config.backbone)
        astra = AstraConfig(rate=config.rate, frame_size=config.frame_size, lm_training=config.lm_training,
                            train_vision=config.train_vision, base=BaseWeights(vlm=config.vlm, backbone=tower))
        navigator = QwenNavigator.from_base(astra, seed=config.init_seed, backbone=backbone)
        navigator.fit_tokenizer(NavProcessor.from_pretrained(config.vlm).tokenizer)
    navigator.configure_training(config.lm_training, config.train_vision, config.train_backbone)
    return navigator


class TrainableAstra(nn.Module):
    """The navigator (as ``.navigator``) with `loss`, `parameter_groups`, `save_trainable`, `load_trainable`."""

    policy_name = POLICY_NAME

    def __init__(self, config: AstraTrainConfig) -> None:
        """Build the navigator of `config` (module doc)."""
        super().__init__()
        self.config = config
        self.navigator = build_navigator(config)
        self._kind_ids: Tensor | None = None  # `kind_token_ids`, tokenised once

    @property
    def tokenizer(self) -> Any:
        """The navigator's tokenizer (what the collator prompts with)."""
        return self.navigator.tokenizer

    def tokens_per_frame(self) -> int:
        """Visual tokens the navigator spends on one frame of the configured size."""
        return int(self.navigator.tokens_per_frame(*self.config.frame_size))

    def forward_batch(self, batch: dict[str, Any]) -> Any:
        """The navigator's output (loss and logits) on an `AstraCollator` batch: frames, or the frozen
        backbone's features of them (``backbone_features``, from a feature cache) in their place."""
        return self.navigator(batch["input_ids"], frames=batch.get("frames"), labels=batch["labels"],
                              attention_mask=batch["attention_mask"], frame_index=batch.get("frame_index"),
                              backbone_features=batch.get("backbone_features"))

    def loss(self, batch: dict[str, Any]) -> Tensor:
        """Mean cross-entropy over the answer tokens of an `AstraCollator` batch (the kind word weighted
        by ``kind_weight``: a weighted mean, the plain one at 1)."""
        out = self.forward_batch(batch)
        if self.config.kind_weight == 1.0:
            return out.loss
        import torch
        import torch.nn.functional as F

        labels = batch["labels"][:, 1:].to(out.logits.device)
        ce = F.cross_entropy(out.logits[:, :-1].float().transpose(1, 2), labels, ignore_index=-100, reduction="none")
        weight = (labels != -100).float()
        weight[torch.isin(labels, self.kind_token_ids().to(labels.device))] *= self.config.kind_weight
        return (ce * weight).sum() / weight.sum().clamp_min(1.0)

    def kind_token_ids(self) -> Tensor:
        """The tokens that tell the answer kinds apart: the first that differ between the two answers."""
        if self._kind_ids is None:
            import torch

            from navmem.policies.astra.prompt import kind_prefix_ids

            frontier, target = kind_prefix_ids(self.tokenizer)
            self._kind_ids = torch.tensor([frontier[-1], target[-1]])
        return self._kind_ids

    def enable_gradient_checkpointing(self) -> None:
        """The language model recomputes its layers' activations in the backward pass (train.gradient_checkpointing)."""
        self.navigator.vlm.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})

    def parameter_groups(self, lr: float) -> list[dict[str, Any]]:
        """One group of every trainable parameter (a frozen backbone left out)."""
        return [{"params": [p for p in self.parameters() if p.requires_grad], "lr": lr, "name": "navigator"}]

    def save_trainable(self, directory: Path) -> None:
        """The trainable weights as safetensors."""
        save_trainable_safetensors(self, directory)

    def load_trainable(self, directory: Path) -> None:
        """Weights `save_trainable` wrote, refused unless they fit this config exactly."""
        load_trainable_safetensors(self, directory)

    def save_processor(self, directory: Path) -> None:
        """The tokenizer (`directory/tokenizer/`), so the saved policy prompts without its base at hand."""
        from navmem.policies.astra.processing import NavProcessor

        if self.tokenizer is not None:
            NavProcessor(self.tokenizer).save_pretrained(directory)


# what `navmem.policies.pretrained` rebuilds a saved astra policy with
CONFIG_CLASS = AstraTrainConfig
TRAINABLE_CLASS = TrainableAstra


def inference_policy(trained: TrainableAstra) -> Any:
    """The navigator an agent prompts, in eval mode."""
    return trained.navigator.eval()


def decision_settings(directory: str | Path) -> dict[str, Any]:
    """The decision-sample settings the data section of a saved policy's run used (``bank_every``,
    ``max_frontiers``, ``current_views``: its train_config.json), so the agent prompts as the model was
    trained; {} when none are recorded (a policy saved outside `navmem train`)."""
    import json

    from navmem.policies.pretrained import TRAIN_CONFIG_FILE

    try:
        config = json.loads((Path(directory) / TRAIN_CONFIG_FILE).read_text())
    except (OSError, ValueError):
        return {}
    data = config.get("data") if isinstance(config, dict) else None
    if not isinstance(data, dict):
        return {}
    return {k: data[k] for k in ("bank_every", "max_frontiers", "current_views") if isinstance(data.get(k), int)}
