"""The compressed-memory navigator's configuration: every setting besides weights, checked on construction.

`AstraConfig` is what a checkpoint's config.json records (with the Hugging Face configs of the parts).
It is the one source of truth for the compression rate: the navigator, its compressor and the
agent read `config.rate`; nothing else stores it.

`BaseWeights` says where the frozen parts come from when a checkpoint is loaded (a checkpoint holds
only the trainable weights): stock Qwen2.5-VL and backbone checkpoints by hub id or path, or — for
the tiny test navigators — random weights from the recorded configs and a seed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from enum import Enum
from typing import Any

from navmem.errors import NavmemError
from navmem.policies.compression import COMPRESSION_RATES
from navmem.policies.astra.vision import QWEN_IMAGE_MEAN, QWEN_IMAGE_STD, QWEN_MAX_PIXELS, QWEN_MIN_PIXELS

POLICY_NAME = "astra"
DEFAULT_VLM_ID = "Qwen/Qwen2.5-VL-3B-Instruct"
DEFAULT_BACKBONE_ID = "facebook/dinov3-vitb16-pretrain-lvd1689m"
# Rate 1 is no compressor (Qwen's own patch embedding on raw pixels); the others are 4^N compressions.
RATES = (1, *COMPRESSION_RATES)
DEFAULT_RATE = 16
DEFAULT_LORA_TARGETS = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")


class LMTraining(str, Enum):
    """How the language model trains: all its weights, LoRA adapters injected in place, or not at all."""

    FULL = "full"
    LORA = "lora"
    FROZEN = "frozen"


def parse_enum(enum: type[Enum], value: object, what: str) -> Any:
    """`value` (a member or its string) as a member of `enum`; NavmemError listing the valid values."""
    if isinstance(value, enum):
        return value
    try:
        return enum(value)
    except ValueError:
        valid = ", ".join(repr(m.value) for m in enum)  # type: ignore[attr-defined]
        raise NavmemError(f"{what} {value!r} is not one of {valid}") from None


def check_rate(rate: object) -> int:
    """`rate` if it is a supported compression rate; NavmemError listing them otherwise."""
    if isinstance(rate, bool) or not isinstance(rate, int) or rate not in RATES:
        raise NavmemError(f"compression rate {rate!r} is not supported; expected one of {RATES}")
    return int(rate)


@dataclass(frozen=True)
class BaseWeights:
    """Where the frozen weights come from: `vlm`/`backbone` hub ids or paths, or random with `random_seed`.

    With `random_seed` set, the stock parts are initialised from the recorded configs exactly as
    `navmem.policies.astra.tiny.tiny_navigator` does (vlm with the seed, backbone with seed + 1).
    """

    vlm: str = DEFAULT_VLM_ID
    backbone: str = DEFAULT_BACKBONE_ID
    random_seed: int | None = None

    def __post_init__(self) -> None:
        """Refuse empty sources and negative seeds."""
        if not isinstance(self.vlm, str) or not self.vlm or not isinstance(self.backbone, str) or not self.backbone:
            raise NavmemError(f"base weights need non-empty vlm and backbone sources, got {self.vlm!r}, {self.backbone!r}")
        if self.random_seed is not None and (isinstance(self.random_seed, bool) or not isinstance(self.random_seed, int)
                                             or self.random_seed < 0):
            raise NavmemError(f"base random_seed must be an integer >= 0 or None, got {self.random_seed!r}")


@dataclass(frozen=True)
class AstraConfig:
    """Everything besides weights that a compressed-memory navigator needs (saved in config.json)."""

    rate: int = DEFAULT_RATE
    hidden_channels: int | None = None  # compressor width; None = backbone width
    frame_size: tuple[int, int] | None = None  # (H, W) every frame must have; None = any size
    lm_training: LMTraining = LMTraining.FULL
    train_vision: bool = False  # Qwen's vision blocks + merger (and patch embed at rate 1)
    lora_rank: int = 16
    lora_alpha: int = 32
    lora_dropout: float = 0.0
    lora_targets: tuple[str, ...] = DEFAULT_LORA_TARGETS
    qwen_image_mean: tuple[float, ...] = QWEN_IMAGE_MEAN
    qwen_image_std: tuple[float, ...] = QWEN_IMAGE_STD
    min_pixels: int = QWEN_MIN_PIXELS
    max_pixels: int = QWEN_MAX_PIXELS
    base: BaseWeights = field(default_factory=BaseWeights)

    def __post_init__(self) -> None:
        """Validate and normalise every field, naming the bad value and the valid ones."""
        check_rate(self.rate)
        set_ = object.__setattr__
        set_(self, "lm_training", parse_enum(LMTraining, self.lm_training, "lm_training"))
        if self.hidden_channels is not None:
            _positive_int(self.hidden_channels, "hidden_channels")
        if self.frame_size is not None:
            if len(self.frame_size) != 2:
                raise NavmemError(f"frame_size must be (height, width), got {self.frame_size!r}")
            set_(self, "frame_size", tuple(_positive_int(v, "frame_size") for v in self.frame_size))
        if not isinstance(self.train_vision, bool):
            raise NavmemError(f"train_vision must be true or false, got {self.train_vision!r}")
        _positive_int(self.lora_rank, "lora_rank")
        _positive_int(self.lora_alpha, "lora_alpha")
        if not isinstance(self.lora_dropout, (int, float)) or not 0.0 <= float(self.lora_dropout) < 1.0:
            raise NavmemError(f"lora_dropout must be in [0, 1), got {self.lora_dropout!r}")
        set_(self, "lora_targets", tuple(str(t) for t in self.lora_targets))
        if not self.lora_targets:
            raise NavmemError("lora_targets must name at least one module")
        for name in ("qwen_image_mean", "qwen_image_std"):
            values = tuple(float(v) for v in getattr(self, name))
            if len(values) != 3 or not all(math.isfinite(v) for v in values):
                raise NavmemError(f"{name} must be three finite numbers, got {getattr(self, name)!r}")
            set_(self, name, values)
        if min(self.qwen_image_std) <= 0:
            raise NavmemError(f"qwen_image_std must be positive, got {self.qwen_image_std}")
        _positive_int(self.min_pixels, "min_pixels")
        if _positive_int(self.max_pixels, "max_pixels") < self.min_pixels:
            raise NavmemError(f"max_pixels {self.max_pixels} is below min_pixels {self.min_pixels}")
        if isinstance(self.base, dict):
            set_(self, "base", _from_dict(BaseWeights, self.base, "base"))
        if not isinstance(self.base, BaseWeights):
            raise NavmemError(f"base must be a BaseWeights, got {type(self.base).__name__}")

    def to_json(self) -> dict[str, Any]:
        """The config as JSON-ready data (enums as their strings, tuples as lists)."""
        data = asdict(self)
        data["lm_training"] = self.lm_training.value
        return data

    @classmethod
    def from_json(cls, data: object, source: str) -> AstraConfig:
        """Parse what `to_json` wrote; NavmemError naming `source` and the field on anything unknown or bad."""
        try:
            return _from_dict(cls, data, source)
        except NavmemError as exc:
            message = str(exc)
            raise NavmemError(message if message.startswith(source) else f"{source}: {message}") from None


def _from_dict(cls: type, data: object, source: str) -> Any:
    if not isinstance(data, dict):
        raise NavmemError(f"{source}: expected a JSON object, got {type(data).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise NavmemError(f"{source}: unknown config keys {unknown}; valid keys: {sorted(known)}")
    try:
        return cls(**data)
    except TypeError as exc:  # a list where a number belongs, and similar
        raise NavmemError(f"{source}: {exc}") from None


def _positive_int(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise NavmemError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)
