"""NavProcessor, frame conversion, and the collator from model-agnostic samples to the navigator's batch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navmem.errors import NavmemError
from navmem.policies.astra.checkpoint import save_checkpoint
from navmem.policies.astra.processing import AstraCollator, NavProcessor
from navmem.policies.astra.prompt import GOAL_IMAGE_TEXT, IGNORE_INDEX, build_navigation_prompt, format_pose
from navmem.policies.backbone import frames_to_tensor
from navmem.policies.astra.tiny import tiny_navigator, tiny_tokenizer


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
    nav = tiny_navigator(rate=4, seed=1)
    save_checkpoint(nav, tmp_path / "ckpt")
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


def _sample(sid: str, n_poses: int, goal_image: bool, h: int = 32, w: int = 48) -> dict:
    poses = [((0.5 * i, 0.0, -1.0 * i), 0.3 * i) for i in range(n_poses)]
    return {
        "sample_id": sid, "instruction": f"find the sofa {sid}", "answer": "The target is at <coordinate>1.00, 2.00</coordinate>.",
        "answer_kind": "target", "frames": torch.rand(n_poses + goal_image, 3, h, w), "poses": poses,
        "goal_image": goal_image, "memory_frames": list(range(n_poses)),
    }


def test_collator_writes_prompts_and_pads(tok):
    items = [_sample("a", 3, False), _sample("b", 1, True), _sample("c", 0, False)]
    batch = AstraCollator(tok, tokens_per_frame=2)(items)
    # independent: each row is the prompt built directly from the sample's pose texts
    for b, it in enumerate(items):
        texts = ([GOAL_IMAGE_TEXT] if it["goal_image"] else []) + [format_pose(p, h) for p, h in it["poses"]]
        ref = build_navigation_prompt(tok, it["instruction"], texts, 2, it["answer"])
        n = ref.input_ids.numel()
        assert torch.equal(batch["input_ids"][b, :n], ref.input_ids)
        assert torch.equal(batch["labels"][b, :n], ref.labels)
        assert batch["attention_mask"][b].sum() == n
        assert (batch["input_ids"][b, n:] == tok.pad_token_id).all() and (batch["labels"][b, n:] == IGNORE_INDEX).all()
    assert batch["num_frames"].tolist() == [3, 2, 0]
    assert torch.equal(batch["frames"], torch.cat([items[0]["frames"], items[1]["frames"]]))
    assert batch["sample_ids"] == ["a", "b", "c"]


def test_collator_refuses_bad_batches(tok):
    with pytest.raises(NavmemError, match="empty batch"):
        AstraCollator(tok, 2)([])
    with pytest.raises(NavmemError, match="share a size"):
        AstraCollator(tok, 2)([_sample("a", 1, False), _sample("b", 1, False, h=16)])
    with pytest.raises(NavmemError, match="2 frames but 1 poses"):
        AstraCollator(tok, 2)([dict(_sample("a", 1, False), frames=torch.rand(2, 3, 8, 8))])
    with pytest.raises(NavmemError, match="tokens_per_frame"):
        AstraCollator(tok, 0)
