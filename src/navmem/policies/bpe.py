"""Offline byte-level BPE tokenizers shaped like Qwen2's, for the tiny random policies.

No tokenizer can be downloaded here, so astra's and hiermem's tiny stand-ins train one in-process
on a fixed corpus. Both need the same thing: Qwen2's pre-tokenisation regex (digits split one by
one, newlines grouped, so segment-wise and whole-string tokenisation agree as they do for the real
tokenizer), byte-level pieces and decoding, and the special tokens first. `train_qwen2_bpe` is that
one recipe; each policy adds its own extra tokens to the result.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tokenizers import Tokenizer

# Qwen2's pre-tokenisation regex.
QWEN2_SPLIT_PATTERN = (
    r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*"
    r"|\s*[\r\n]+|\s+(?!\S)|\s+"
)


def train_qwen2_bpe(lines: Iterable[str], vocab_size: int, special_tokens: Iterable[str]) -> Tokenizer:
    """A byte-level BPE trained on `lines` with Qwen2's split pattern; `special_tokens` get ids 0, 1, ...

    Deterministic: the same lines, size and tokens give the same vocabulary.
    """
    from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers, trainers

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [
            pre_tokenizers.Split(Regex(QWEN2_SPLIT_PATTERN), behavior="isolated"),
            pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
        ]
    )
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        special_tokens=list(special_tokens),
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(list(lines), trainer=trainer)
    return tok
