"""NavProcessor and frame conversion."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navmem.errors import NavmemError
from navmem.models.processor import NavProcessor, frames_to_tensor
from navmem.models.tiny import tiny_navigator, tiny_tokenizer


def test_frames_to_tensor():
    rgb = np.zeros((2, 4, 5, 3), dtype=np.uint8)
    rgb[0, 1, 2] = (255, 0, 51)
    out = frames_to_tensor(rgb)
    assert out.shape == (2, 3, 4, 5) and out.dtype == torch.float32
    assert out[0, :, 1, 2].tolist() == pytest.approx([1.0, 0.0, 0.2])
    assert frames_to_tensor([rgb[0], rgb[1]]).shape == (2, 3, 4, 5)
    assert frames_to_tensor(rgb[0]).shape == (1, 3, 4, 5)
    with pytest.raises(NavmemError, match="uint8"):
        frames_to_tensor(rgb.astype(np.float32))
    with pytest.raises(NavmemError, match="RGB"):
        frames_to_tensor(np.zeros((4, 5), dtype=np.uint8))


def test_processor_round_trip_inside_a_checkpoint(tmp_path, tok):
    proc = NavProcessor(tok)
    nav = tiny_navigator(rate=4, seed=1)
    nav.save_pretrained(tmp_path / "ckpt", processor=proc)
    again = NavProcessor.from_pretrained(tmp_path / "ckpt")
    text = "pose x=1.00 y=2.00 heading=90<|vision_start|><|image_pad|><|vision_end|><coordinate>1, 2</coordinate>"
    assert again.tokenizer(text)["input_ids"] == tok(text)["input_ids"]
    assert again.image_token_id == nav.image_token_id


def test_processor_adds_coordinate_tags_and_rejects_non_qwen_tokenizers():
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    backend = Tokenizer(models.WordLevel({"[UNK]": 0, "a": 1}, unk_token="[UNK]"))
    backend.pre_tokenizer = pre_tokenizers.Whitespace()
    plain = PreTrainedTokenizerFast(tokenizer_object=backend, unk_token="[UNK]")
    with pytest.raises(NavmemError, match="<\\|im_start\\|>"):
        NavProcessor(plain)
    plain.add_special_tokens({"additional_special_tokens": ["<|im_start|>", "<|im_end|>", "<|vision_start|>",
                                                            "<|vision_end|>", "<|image_pad|>"]})
    proc = NavProcessor(plain)
    assert "<coordinate>" in proc.tokenizer.get_vocab() and "</coordinate>" in proc.tokenizer.get_vocab()


def test_fit_tokenizer(tok):
    nav = tiny_navigator(rate=4, seed=1)
    nav.fit_tokenizer(tok)  # the tiny vocabulary fits: nothing changes
    vocab = nav.vlm.config.text_config.vocab_size
    assert nav.vlm.get_input_embeddings().weight.shape[0] == vocab
    bigger = tiny_tokenizer()  # a fresh one: the session fixture must stay unchanged
    bigger.add_tokens([f"<extra_{i}>" for i in range(vocab - len(bigger) + 3)])
    nav.fit_tokenizer(bigger)
    assert nav.vlm.get_input_embeddings().weight.shape[0] >= len(bigger)
