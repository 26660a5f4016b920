"""Tiny, offline stand-ins for the real checkpoints: a tokenizer and random-weight navigators.

No weights can be downloaded in tests, so everything here is built from code:

* `tiny_tokenizer()` — a byte-level BPE tokenizer trained in-process on a fixed navigation corpus,
  pre-tokenised with Qwen2's split pattern, carrying Qwen's special tokens (`<|im_start|>`,
  `<|vision_start|>`, `<|image_pad|>`, ...) plus `<coordinate>` / `</coordinate>`, and a chat
  template with Qwen2.5-VL's layout. Same call → same vocabulary (BPE training is deterministic).
* `tiny_qwen_config(shape)`, `tiny_backbone_config()` — miniature Qwen2.5-VL / DINOv3 configs with the
  real architecture (window attention, full-attention block, M-RoPE sections, registers); `TinyShape`
  sizes the language model (the memory benchmark keeps Qwen2.5-VL-3B's proportions in it).
* `tiny_navigator(rate, seed, ...)` — a `QwenNavigator` with random weights from those configs and the
  tiny tokenizer attached, so that it saves as a complete checkpoint.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

from navmem.errors import NavmemError
from navmem.policies.astra.configuration import DEFAULT_RATE, AstraConfig, BaseWeights, LMTraining
from navmem.policies.bpe import train_qwen2_bpe

if TYPE_CHECKING:
    from transformers import PreTrainedTokenizerFast

    from navmem.policies.astra.modeling import QwenNavigator
    from navmem.policies.backbone import VisionBackbone

# What a tiny navigator's config records as its base: random weights, never a download.
TINY_VLM_SOURCE = "tiny-qwen2.5-vl"
TINY_BACKBONE_SOURCE = "tiny-dinov3"

# Qwen2's special tokens, in Qwen's own order, then navmem's answer tags.
QWEN_SPECIAL_TOKENS = (
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|object_ref_start|>",
    "<|object_ref_end|>",
    "<|box_start|>",
    "<|box_end|>",
    "<|quad_start|>",
    "<|quad_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|vision_pad|>",
    "<|image_pad|>",
    "<|video_pad|>",
)
COORDINATE_TOKENS = ("<coordinate>", "</coordinate>")

# The chat template of Qwen2.5-VL, reduced to text and images (what navmem uses).
QWEN_CHAT_TEMPLATE = (
    "{% for message in messages %}"
    "{% if loop.first and message['role'] != 'system' %}"
    "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n{% endif %}"
    "<|im_start|>{{ message['role'] }}\n"
    "{% if message['content'] is string %}{{ message['content'] }}<|im_end|>\n"
    "{% else %}{% for content in message['content'] %}"
    "{% if content['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif content['type'] == 'text' %}{{ content['text'] }}{% endif %}"
    "{% endfor %}<|im_end|>\n{% endif %}{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)

_CORPUS_WORDS = (
    "You are a navigation agent in an indoor house. Find the goal object described by the instruction. "
    "Go to the chair in the kitchen. Find a bed in the bedroom. Walk to the sofa next to the table. "
    "Instruction: Frame pose x z heading metres degrees. Where should you go next? Answer with the "
    "frontier or the target as a coordinate. The next frontier is at the target is at "
    "toilet tv plant sink refrigerator oven bathroom living room dining hallway office door window"
)


def _corpus() -> list[str]:
    """Fixed training text: prompt words plus every kind of number a pose or answer holds."""
    lines = [_CORPUS_WORDS] * 4
    lines += [f"x={x / 4:.2f}, z={-x / 3:.2f}, heading={x * 15 % 360}" for x in range(-40, 41)]
    lines += [f"<coordinate>{x / 10:.1f}, {-x / 7:.1f}</coordinate>" for x in range(-30, 31)]
    return lines


@functools.lru_cache(maxsize=4)
def _tokenizer_json(vocab_size: int) -> str:
    """The serialised backend tokenizer (cached: training takes a few milliseconds, still)."""
    tok = train_qwen2_bpe(_corpus(), vocab_size, QWEN_SPECIAL_TOKENS)
    tok.add_tokens(list(COORDINATE_TOKENS))
    return tok.to_str()


def tiny_tokenizer(vocab_size: int = 600) -> PreTrainedTokenizerFast:
    """An offline tokenizer with Qwen's special tokens, `<coordinate>` tags and chat template."""
    from tokenizers import Tokenizer
    from transformers import PreTrainedTokenizerFast

    backend = Tokenizer.from_str(_tokenizer_json(vocab_size))
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=backend,
        eos_token="<|im_end|>",
        pad_token="<|endoftext|>",
        extra_special_tokens=list(QWEN_SPECIAL_TOKENS[1:]),
        chat_template=QWEN_CHAT_TEMPLATE,
    )
    # Qwen2_5_VLProcessor reads these attributes when present.
    tokenizer.image_token = "<|image_pad|>"
    tokenizer.video_token = "<|video_pad|>"
    return tokenizer


@dataclass(frozen=True)
class TinyShape:
    """Sizes of the tiny language model; the vision tower and backbone stay miniature."""

    hidden_size: int = 64
    intermediate_size: int = 128
    num_hidden_layers: int = 2
    num_attention_heads: int = 4
    num_key_value_heads: int = 2
    max_position_embeddings: int = 4096

    def __post_init__(self) -> None:
        """Refuse sizes Qwen's attention cannot take, naming them."""
        for name in ("hidden_size", "intermediate_size", "num_hidden_layers", "num_attention_heads",
                     "num_key_value_heads", "max_position_embeddings"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise NavmemError(f"tiny {name} must be an integer >= 1, got {value!r}")
        if self.hidden_size % self.num_attention_heads or self.num_attention_heads % self.num_key_value_heads:
            raise NavmemError(
                f"tiny shape: {self.num_attention_heads} heads must divide hidden size {self.hidden_size} "
                f"and be a multiple of {self.num_key_value_heads} key/value heads"
            )


def tiny_qwen_config(shape: TinyShape = TinyShape(), vocab_size: int | None = None) -> object:
    """A miniature `Qwen2_5_VLConfig` with token ids matching `tiny_tokenizer()`, its text model sized by `shape`."""
    from transformers import Qwen2_5_VLConfig

    tok = tiny_tokenizer()
    ids = {t: tok.convert_tokens_to_ids(t) for t in QWEN_SPECIAL_TOKENS}
    vocab = vocab_size or (-(-len(tok) // 64) * 64)
    vision = {
        "depth": 2,
        "hidden_size": 32,
        "intermediate_size": 64,
        "num_heads": 2,
        "out_hidden_size": None,
        "patch_size": 14,
        "spatial_merge_size": 2,
        "temporal_patch_size": 2,
        "window_size": 112,
        "fullatt_block_indexes": [1],
    }
    text = {
        "vocab_size": vocab,
        "hidden_size": shape.hidden_size,
        "intermediate_size": shape.intermediate_size,
        "num_hidden_layers": shape.num_hidden_layers,
        "num_attention_heads": shape.num_attention_heads,
        "num_key_value_heads": shape.num_key_value_heads,
        "max_position_embeddings": shape.max_position_embeddings,
        "bos_token_id": ids["<|endoftext|>"],
        "eos_token_id": ids["<|im_end|>"],
        "pad_token_id": ids["<|endoftext|>"],
    }
    vision["out_hidden_size"] = shape.hidden_size
    # M-RoPE splits head_dim/2 frequencies into (temporal, height, width) sections.
    half = shape.hidden_size // shape.num_attention_heads // 2
    t_sec = half // 4
    h_sec = (half - t_sec) // 2
    text["rope_parameters"] = {
        "rope_type": "default",
        "rope_theta": 1_000_000.0,
        "mrope_section": [t_sec, h_sec, half - t_sec - h_sec],
    }
    return Qwen2_5_VLConfig(
        text_config=text,
        vision_config=vision,
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
        tie_word_embeddings=False,
    )


def tiny_backbone_config() -> object:
    """A miniature DINOv3 ViT config (patch 16, 4 register tokens)."""
    from transformers import DINOv3ViTConfig

    return DINOv3ViTConfig(
        patch_size=16, hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
        num_register_tokens=4, image_size=224,
    )


def tiny_navigator(
    rate: int = DEFAULT_RATE,
    seed: int = 0,
    lm_training: LMTraining | str = LMTraining.FULL,
    frame_size: tuple[int, int] | None = None,
    hidden_channels: int | None = None,
    shape: TinyShape = TinyShape(),
    backbone: VisionBackbone | None = None,
    backbone_source: str = TINY_BACKBONE_SOURCE,
) -> QwenNavigator:
    """A `QwenNavigator` with random weights (depending only on `seed`) from the tiny configs.

    Its config records a random base (`BaseWeights.random_seed = seed`), so a checkpoint of it
    rebuilds the frozen parts exactly. `backbone` (a pretrained tower, read from the directory
    `backbone_source`) takes the random tiny DINOv3's place; the compressor is sized to it.
    """
    from navmem.policies.astra.modeling import QwenNavigator

    if (backbone is None) != (backbone_source == TINY_BACKBONE_SOURCE):
        raise NavmemError("tiny_navigator: a pretrained backbone needs its source directory, and only it")
    config = AstraConfig(
        rate=rate, hidden_channels=hidden_channels, frame_size=frame_size, lm_training=lm_training,
        base=BaseWeights(vlm=TINY_VLM_SOURCE, backbone=backbone_source, random_seed=seed),
    )  # fmt: skip
    return QwenNavigator.from_random(
        tiny_qwen_config(shape), tiny_backbone_config() if rate != 1 and backbone is None else None, config,
        tokenizer=tiny_tokenizer(), backbone=backbone,
    )
