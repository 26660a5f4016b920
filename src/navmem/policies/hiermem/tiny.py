"""Tiny, offline stand-ins for LLaVA-OneVision: a tokenizer and miniature configs with random weights.

No weights can be downloaded here, so tests, the CPU recipe and the agent without a checkpoint build
everything from code:

* `tiny_tokenizer()` — byte-level BPE trained in-process on a fixed navigation corpus with Qwen2's
  split pattern (`navmem.policies.bpe`, as astra's tiny tokenizer), carrying Qwen's special tokens, LLaVA-OneVision's
  `<image>` / `<video>` tokens and the four action words as whole tokens. Same call → same vocabulary.
* `tiny_llava_config(...)` — a `LlavaOnevisionConfig` with SigLIP at 32–64 px (patch 8) and a Qwen2
  128 wide with 2–4 layers, token ids matching the tokenizer.
* `tiny_policy(config, seed, **overrides)` — a `HierMemPolicy` with random weights from those.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any

import torch

from navmem.policies.bpe import train_qwen2_bpe
from navmem.policies.hiermem.configuration import ACTION_WORDS, HierMemConfig

if TYPE_CHECKING:
    from transformers import LlavaOnevisionConfig, PreTrainedTokenizerFast

    from navmem.policies.hiermem.modeling import HierMemPolicy

QWEN_SPECIAL_TOKENS = ("<|endoftext|>", "<|im_start|>", "<|im_end|>")
LLAVA_TOKENS = ("<image>", "<video>")  # LLaVA-OneVision's additions to Qwen2's vocabulary

CHAT_TEMPLATE = (
    "{% for message in messages %}<|im_start|>{{ message['role'] }}\n{{ message['content'] }}<|im_end|>\n"
    "{% endfor %}{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)

_CORPUS = (
    "You are a helpful assistant. You are a robot navigating a house. Instruction: move to the chair "
    "in the kitchen. Go to the bed in the bedroom next to the window. Walk to the sofa near the table, "
    "then find the toilet in the bathroom. History: Now: Choose the next action: stop, forward, left or "
    "right. system user assistant living room dining hallway office door plant tv sink oven lamp desk "
    "shelf cabinet refrigerator towel picture counter the a an of on at by with from into past first"
)


def _scene_words() -> str:
    """Every word an instruction can name: the house generator's categories, rooms, colours and materials.

    In the corpus, so that each becomes one or two whole tokens as in Qwen2's real vocabulary. Split
    into bytes ("Ġs i d e bo ar d"), a category is a spelling puzzle that a 2-layer random LM must
    solve before it can ground it (docs/log.md, run 4).
    """
    from navmem.scene.categories import CATEGORIES, COLORS, MATERIALS, ROOM_KINDS

    names = [*CATEGORIES, *ROOM_KINDS, *COLORS, *MATERIALS]
    return " ".join(f"the {n}" for n in names)


@functools.lru_cache(maxsize=4)
def _tokenizer_json(vocab_size: int) -> str:
    """The serialised backend tokenizer (cached: BPE training is deterministic, but not free)."""
    tok = train_qwen2_bpe([_CORPUS] * 4 + [_scene_words()] * 8, vocab_size, QWEN_SPECIAL_TOKENS)
    tok.add_special_tokens(list(LLAVA_TOKENS))
    # whole-word tokens, so the four action logits are four single tokens as in Qwen2's real vocabulary
    tok.add_tokens(list(ACTION_WORDS))
    return tok.to_str()


def tiny_tokenizer(vocab_size: int = 1024) -> PreTrainedTokenizerFast:
    """An offline tokenizer with Qwen's chat tokens, `<image>` / `<video>` and the action words."""
    from tokenizers import Tokenizer
    from transformers import PreTrainedTokenizerFast

    backend = Tokenizer.from_str(_tokenizer_json(vocab_size))
    return PreTrainedTokenizerFast(
        tokenizer_object=backend,
        eos_token="<|im_end|>",
        pad_token="<|endoftext|>",
        extra_special_tokens=list(QWEN_SPECIAL_TOKENS[1:]) + list(LLAVA_TOKENS),
        chat_template=CHAT_TEMPLATE,
    )


def tiny_llava_config(
    image_size: int = 32,
    patch_size: int = 8,
    vision_hidden: int = 32,
    vision_layers: int = 2,
    hidden_size: int = 128,
    num_layers: int = 2,
    vision_config: dict[str, Any] | None = None,
    **text_overrides: Any,
) -> LlavaOnevisionConfig:
    """A miniature LLaVA-OneVision (SigLIP tower + 2-layer GELU projector + Qwen2) matching `tiny_tokenizer()`.

    `vision_config` (a `SiglipVisionConfig` as a dict: a pretrained tower's own) replaces the tiny
    tower, and with it `image_size`, `patch_size`, `vision_hidden` and `vision_layers`.
    """
    from transformers import LlavaOnevisionConfig

    tok = tiny_tokenizer()
    vocab = -(-len(tok) // 64) * 64
    text = {
        "model_type": "qwen2",
        "vocab_size": vocab,
        "hidden_size": hidden_size,
        "intermediate_size": 2 * hidden_size,
        "num_hidden_layers": num_layers,
        "num_attention_heads": 4,
        "num_key_value_heads": 2,
        "max_position_embeddings": 4096,
        "bos_token_id": tok.convert_tokens_to_ids("<|endoftext|>"),
        "eos_token_id": tok.convert_tokens_to_ids("<|im_end|>"),
        "pad_token_id": tok.convert_tokens_to_ids("<|endoftext|>"),
        "tie_word_embeddings": False,
    }
    text.update(text_overrides)
    vision = {
        "model_type": "siglip_vision_model",
        "hidden_size": vision_hidden,
        "intermediate_size": 2 * vision_hidden,
        "num_hidden_layers": vision_layers,
        "num_attention_heads": 2,
        "image_size": image_size,
        "patch_size": patch_size,
        "vision_use_head": False,
    }
    if vision_config is not None:
        vision = dict(vision_config)
    return LlavaOnevisionConfig(
        vision_config=vision,
        text_config=text,
        image_token_index=tok.convert_tokens_to_ids("<image>"),
        video_token_index=tok.convert_tokens_to_ids("<video>"),
        vision_feature_layer=-1,
        vision_feature_select_strategy="full",
        tie_word_embeddings=False,
    )


def tiny_llava(config: LlavaOnevisionConfig | None = None, seed: int = 0) -> Any:
    """Stock `LlavaOnevisionForConditionalGeneration` with random weights that depend only on `seed`."""
    from transformers import LlavaOnevisionForConditionalGeneration

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = LlavaOnevisionForConditionalGeneration(config or tiny_llava_config())
    return model.eval()


def tiny_policy(config: HierMemConfig | None = None, seed: int = 0, **llava: Any) -> HierMemPolicy:
    """A `HierMemPolicy` with random weights from the tiny configs (`llava` goes to `tiny_llava_config`).

    Without a config: W=4, M=8 slots, both embeddings, the vision tower trainable (it is random).
    """
    from navmem.policies.hiermem.modeling import HierMemPolicy
    from navmem.policies.hiermem.processing import HierMemProcessor

    llava_config = tiny_llava_config(**llava)
    size = int(llava_config.vision_config.image_size)
    if config is None:
        config = HierMemConfig(window=4, long_term=8, frame_size=size, train_vision_tower=True)
    elif config.frame_size != size:
        config = config.replace(frame_size=size)
    processor = HierMemProcessor(tiny_tokenizer(), config, llava_config)
    return HierMemPolicy(tiny_llava(llava_config, seed), config, processor, seed=seed + 1)
