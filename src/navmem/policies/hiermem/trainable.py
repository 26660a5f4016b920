"""`HierMemPolicy` behind the training loop's contract (``loss``, ``parameter_groups``, the trainable weights).

`navmem train` needs a policy built from one flat dataclass config (every field settable with
``--set policy.KEY=VALUE``), with ``loss``, ``parameter_groups``, ``save_trainable`` and
``load_trainable``. `TrainableHierMem` is that thin wrapper: it builds the policy from
`HierMemTrainConfig` — the tiny random LLaVA-OneVision of `navmem.policies.hiermem.tiny`
(``base="tiny"``), on a pretrained SigLIP tower when ``backbone`` names one (`navmem.policies.hiermem.tower`:
its config and weights, frozen unless ``train_vision_tower``), or a stock LLaVA-OneVision directory
(``base=PATH``, the GPU recipes) — and forwards everything else to the `HierMemPolicy` it holds as ``.policy``.

A run's saved policy (`RUN/checkpoints/<step>/pretrained_model/`, `navmem.policies.pretrained`:
``config.json`` with this config, ``model.safetensors``, the tokenizer) holds only what trained;
loading rebuilds the policy from `CONFIG_CLASS` (the random init of the tiny model depends only on
``init_seed``; a stock base and a frozen tower are read from their directories again, the tower
checked against the sha256 the run recorded) and loads the trained weights, so
`navmem eval --agent hiermem --checkpoint RUN` works on what `navmem train` wrote.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torch import Tensor, nn

from navmem.errors import NavmemError
from navmem.policies.hiermem.configuration import QUESTION_TEXT, SYSTEM_PROMPT, TASK_TEXT, HierMemConfig
from navmem.policies.hiermem.tower import SiglipTower, check_frame_size, check_tower_sha256, read_tower
from navmem.policies.weights import load_trainable_safetensors, save_trainable_safetensors

POLICY_NAME = "hiermem"
TINY_IMAGE_SIZE = 48  # the tiny random tower's frames (docs/log.md: hiermem-cpu's runs 2-3)
_HIERMEM_FIELDS = ("window", "long_term", "long_term_unit", "slot_grid", "history_grid", "aggregator", "temporal_embedding",
                   "segment_embedding", "train_vision_tower", "train_projector", "train_language_model",
                   "system_prompt", "task_text", "question_text", "aux_target_bins", "aux_weight",
                   "aux_semantic_weight", "aux_semantic_tied")


@dataclass(frozen=True)
class HierMemTrainConfig:
    """The policy section of a hiermem recipe: memory layout, what trains, the base model and its size."""

    base: str = "tiny"  # "tiny" (random init from code) or a stock LLaVA-OneVision directory
    # a pretrained SigLIP tower for the tiny base (`navmem train vision-cpu`'s RUN/backbone, or any stock
    # SiglipVisionModel directory): its config replaces the tiny tower's and its weights are loaded;
    # "" = the tiny random tower. `resolve_config` makes it absolute and records its weights' sha256:
    # a policy whose recorded sha256 differs from the directory's weights is refused.
    backbone: str = ""
    backbone_sha256: str = ""
    window: int = 4  # W: previous frames in full next to the current one
    long_term: int = 8  # M (in long_term_unit)
    long_term_unit: str = "slots"
    slot_grid: int = 1
    history_grid: int = 0  # the W previous frames pooled to this grid side (HierMemConfig's doc); 0 = not
    aggregator: str = "mean_mlp"
    temporal_embedding: bool = True
    segment_embedding: bool = True
    # None: frozen with a backbone (Move-to-Anything freezes its SigLIP), trained without (a random tower must learn)
    train_vision_tower: bool | None = None
    train_projector: bool = True
    train_language_model: bool = True
    # the prompt's fixed words (a shorter prompt is a cheaper step for a model that learns them anyway)
    system_prompt: str = SYSTEM_PROMPT
    task_text: str = TASK_TEXT
    question_text: str = QUESTION_TEXT
    # the auxiliary "where is the goal in this frame" head (HierMemConfig's doc); 0 bins = off
    aux_target_bins: int = 0
    aux_weight: float = 0.5
    aux_semantic_weight: float = 0.0  # the per-token semantic head (HierMemConfig's doc); 0 = off
    aux_semantic_tied: bool = False
    # the tiny model (ignored with a stock base); a backbone sets the tower's own sizes, and
    # image_size must then be its image size (0: whatever the tower's is, TINY_IMAGE_SIZE without one)
    image_size: int = TINY_IMAGE_SIZE
    patch_size: int = 8
    vision_hidden: int = 64
    vision_layers: int = 2
    hidden_size: int = 128
    num_layers: int = 2
    init_seed: int = 0  # the tiny model's random weights and the memory modules' init
    # learning-rate multipliers of the parts (x train.lr)
    vision_lr_scale: float = 1.0
    projector_lr_scale: float = 1.0
    memory_lr_scale: float = 1.0

    @property
    def tower_trains(self) -> bool:
        """Whether the vision tower trains: `train_vision_tower`, or when None, only without a backbone."""
        return not self.backbone if self.train_vision_tower is None else bool(self.train_vision_tower)

    def hiermem(self, frame_size: int, tower: SiglipTower | None = None) -> HierMemConfig:
        """The `HierMemConfig` this section describes, for frames of `frame_size` (normalised as `tower` says)."""
        values: dict[str, Any] = {k: getattr(self, k) for k in _HIERMEM_FIELDS}
        values["train_vision_tower"] = self.tower_trains
        if tower is not None:
            values.update(image_mean=tower.image_mean, image_std=tower.image_std)
        return HierMemConfig(frame_size=int(frame_size), **values)


def resolve_config(config: HierMemTrainConfig) -> HierMemTrainConfig:
    """`config` as a run records it: the backbone's path absolute and its sha256 filled in, the frame size
    and whether the tower trains made explicit. Refused by name: a directory that is no SigLIP tower, a
    frame size it cannot take, a recorded sha256 its weights no longer have, a backbone with a stock base."""
    return _resolved(config)[0]


def _resolved(config: HierMemTrainConfig) -> tuple[HierMemTrainConfig, SiglipTower | None]:
    from dataclasses import replace

    if not config.backbone:
        if config.backbone_sha256:
            raise NavmemError("policy.backbone_sha256 is set without a policy.backbone")
        return replace(config, image_size=config.image_size or TINY_IMAGE_SIZE,
                       train_vision_tower=config.tower_trains), None
    if config.base != "tiny":
        raise NavmemError(f"policy.backbone applies to the tiny base; policy.base {config.base} brings its own tower")
    tower = read_tower(config.backbone)
    check_tower_sha256(tower, config.backbone_sha256)
    size = config.image_size or tower.image_size
    check_frame_size(tower, size)
    return replace(config, backbone=str(tower.path), backbone_sha256=tower.sha256, image_size=size,
                   train_vision_tower=config.tower_trains), tower


class TrainableHierMem(nn.Module):
    """A `HierMemPolicy` (``.policy``) with the training loop's contract."""

    def __init__(self, config: HierMemTrainConfig) -> None:
        """Build the policy from `config` (NavmemError for a bad setting or a missing base directory)."""
        super().__init__()
        if not isinstance(config, HierMemTrainConfig):
            raise NavmemError(f"hiermem policy: expected a HierMemTrainConfig, got {type(config).__name__}")
        # the tower is read (and its weights hashed) once, for the config it records and the policy alike
        self.config, tower = _resolved(config)
        self.policy = _build_resolved(self.config, tower)

    @property
    def processor(self) -> Any:
        """The policy's processor (the recipe's collator tokenises with it)."""
        return self.policy.processor

    def forward(self, batch: dict[str, Any]) -> Tensor:
        """The loss (the loop's `LossModule` calls `loss`; DDP needs the work inside some forward)."""
        return self.policy(batch, loss=True)

    def loss(self, batch: dict[str, Any]) -> Tensor:
        """Inflection-weighted cross-entropy over the four action logits (`HierMemPolicy.loss`)."""
        return self.policy(batch, loss=True)

    def action_logits(self, batch: dict[str, Any]) -> Tensor:
        """(B, 4) action logits."""
        return self.policy.action_logits(batch)

    def parameter_groups(self, lr: float) -> list[dict[str, Any]]:
        """One AdamW group per trained part; the tower, projector and memory at their `*_lr_scale`."""
        c = self.config
        lrs = {"vision_tower": lr * c.vision_lr_scale, "projector": lr * c.projector_lr_scale,
               "memory": lr * c.memory_lr_scale}
        return self.policy.parameter_groups(lr, lrs)

    def enable_gradient_checkpointing(self) -> None:
        """The LM's gradient checkpointing (train.gradient_checkpointing)."""
        self.policy.gradient_checkpointing_enable()

    def lora_target_modules(self) -> list[str]:
        """The language model's attention and MLP projections (train.lora_rank > 0)."""
        return ["q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj"]

    def save_trainable(self, directory: Path) -> None:
        """The trained parameters as safetensors."""
        save_trainable_safetensors(self, directory)

    def load_trainable(self, directory: Path) -> None:
        """Read back `save_trainable`'s file; NavmemError when it does not fit."""
        load_trainable_safetensors(self, directory)

    def save_processor(self, directory: Path) -> None:
        """The tokenizer files, beside the weights of the saved policy."""
        self.policy.processor.save_pretrained(directory)


def build_policy(config: HierMemTrainConfig) -> Any:
    """The `HierMemPolicy` of `config`: tiny random weights (seeded) — with a pretrained SigLIP tower's
    config and weights when `backbone` names one — or a stock LLaVA-OneVision directory."""
    return _build_resolved(*_resolved(config))


def _build_resolved(config: HierMemTrainConfig, tower: SiglipTower | None) -> Any:
    """`build_policy` of a config `_resolved` already, with the tower it read."""
    if config.base == "tiny":
        from navmem.policies.hiermem.tiny import tiny_policy
        from navmem.policies.hiermem.tower import load_tower_weights

        hier = config.hiermem(config.image_size, tower)
        policy = tiny_policy(hier, seed=config.init_seed, **_tiny_sizes(config, tower))
        if tower is not None:
            load_tower_weights(policy.llava.model.vision_tower, tower)
        return policy
    from navmem.policies.hiermem.checkpoint import policy_from_llava

    # frame_size follows the stock tower's image_size (policy_from_llava replaces it)
    return policy_from_llava(config.base, config.hiermem(384), seed=config.init_seed)


def _tiny_sizes(config: HierMemTrainConfig, tower: SiglipTower | None) -> dict[str, Any]:
    """`tiny_llava_config`'s arguments: the tiny tower's sizes, or the pretrained tower's own config."""
    sizes: dict[str, Any] = {"image_size": config.image_size, "patch_size": config.patch_size,
                             "vision_hidden": config.vision_hidden, "vision_layers": config.vision_layers,
                             "hidden_size": config.hidden_size, "num_layers": config.num_layers}
    if tower is not None:
        sizes["vision_config"] = tower.vision_config
    return sizes


# what `navmem.policies.pretrained` rebuilds a saved hiermem policy with
CONFIG_CLASS = HierMemTrainConfig
TRAINABLE_CLASS = TrainableHierMem


def inference_policy(trained: TrainableHierMem) -> Any:
    """The `HierMemPolicy` an agent streams frames through, in eval mode."""
    return trained.policy.eval()


def trainable_summary(module: nn.Module) -> dict[str, int]:
    """Trained and total parameter counts (for the run's log)."""
    total = sum(p.numel() for p in module.parameters())
    trained = sum(p.numel() for p in module.parameters() if p.requires_grad)
    return {"parameters": int(total), "trained": int(trained)}


def make_processor(config: HierMemTrainConfig) -> Any:
    """The `HierMemProcessor` the policy of `config` uses, without building the model (data collation)."""
    from navmem.policies.hiermem.processing import HierMemProcessor

    if config.base == "tiny":
        from navmem.policies.hiermem.tiny import tiny_llava_config, tiny_tokenizer

        config, tower = _resolved(config)
        llava = tiny_llava_config(**_tiny_sizes(config, tower))
        return HierMemProcessor(tiny_tokenizer(), config.hiermem(config.image_size, tower), llava)
    from transformers import AutoTokenizer, LlavaOnevisionConfig

    path = Path(config.base)
    if not path.is_dir():
        raise NavmemError(f"policy.base {path}: no such LLaVA-OneVision directory (weights cannot be downloaded here)")
    try:
        llava = LlavaOnevisionConfig.from_pretrained(str(path), local_files_only=True)
        tokenizer = AutoTokenizer.from_pretrained(str(path), local_files_only=True)
    except (OSError, ValueError) as exc:
        raise NavmemError(f"policy.base {path}: not a LLaVA-OneVision checkpoint ({type(exc).__name__})") from None
    return HierMemProcessor(tokenizer, config.hiermem(int(llava.vision_config.image_size)), llava)
