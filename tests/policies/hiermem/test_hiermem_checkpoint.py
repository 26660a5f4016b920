"""save_checkpoint / load_checkpoint: round trip, atomic replacement, and one-line errors for bad directories."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from navmem.errors import NavmemError
from navmem.policies.hiermem.checkpoint import load_checkpoint, policy_from_llava, save_checkpoint
from navmem.policies.hiermem.configuration import HierMemConfig
from navmem.policies.hiermem.tiny import tiny_llava, tiny_llava_config, tiny_tokenizer

CONFIG = HierMemConfig(window=2, long_term=3, frame_size=32, aggregator="mean_mlp", train_vision_tower=True)


@pytest.fixture(scope="module")
def saved(tmp_path_factory, policy_of) -> tuple[Path, object]:
    policy = policy_of(CONFIG, seed=3)
    path = tmp_path_factory.mktemp("ckpt") / "policy"
    save_checkpoint(policy, path)
    return path, policy


def test_round_trip_gives_the_same_logits_and_config(saved, frames) -> None:
    path, policy = saved
    meta = json.loads((path / "config.json").read_text())
    assert meta["policy"] == "hiermem" and meta["hiermem"]["window"] == 2
    loaded = load_checkpoint(path)
    assert loaded.config == policy.config and not loaded.training
    batch = policy.processor.collate([{"frames": frames(7, seed=2), "instruction": "go to the oven"}])
    with torch.no_grad():
        assert torch.equal(loaded.action_logits(batch), policy.action_logits(batch))
    assert loaded.processor.action_token_ids == policy.processor.action_token_ids


def test_saving_again_replaces_the_directory_whole(saved, tmp_path, policy_of) -> None:
    path = tmp_path / "p"
    save_checkpoint(saved[1], path)
    (path / "stale.txt").write_text("x")
    other = policy_of(CONFIG.replace(window=1), seed=4)
    save_checkpoint(other, path)
    assert not (path / "stale.txt").exists()
    assert load_checkpoint(path).config.window == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p"]  # no temporary left behind


def _copy(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for f in src.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    return dst


def test_bad_checkpoints_are_one_line_errors(saved, tmp_path) -> None:
    path, _ = saved
    cases = {}
    cases["no such"] = tmp_path / "absent"
    d = _copy(path, tmp_path / "noconfig")
    (d / "config.json").unlink()
    cases["no config.json"] = d
    d = _copy(path, tmp_path / "badjson")
    (d / "config.json").write_text("{not json")
    cases["not valid JSON"] = d
    d = _copy(path, tmp_path / "other")
    meta = json.loads((d / "config.json").read_text())
    (d / "config.json").write_text(json.dumps({**meta, "policy": "astra"}))
    cases["policy 'astra', not 'hiermem'"] = d
    d = _copy(path, tmp_path / "truncated")
    data = (d / "model.safetensors").read_bytes()
    (d / "model.safetensors").write_bytes(data[: len(data) // 2])
    cases["truncated or altered"] = d
    d = _copy(path, tmp_path / "noweights")
    (d / "model.safetensors").unlink()
    cases["model.safetensors: missing"] = d
    d = _copy(path, tmp_path / "badfield")
    (d / "config.json").write_text(json.dumps({**meta, "hiermem": {**meta["hiermem"], "window": "two"}}))
    cases["window must be an int"] = d
    for message, directory in cases.items():
        with pytest.raises(NavmemError, match=message.replace("(", r"\(")) as info:
            load_checkpoint(directory)
        assert "\n" not in str(info.value), message


def test_policy_from_a_stock_llava_directory(tmp_path, frames) -> None:
    stock = tiny_llava(tiny_llava_config(), seed=5)
    stock.save_pretrained(str(tmp_path / "llava"))
    tiny_tokenizer().save_pretrained(str(tmp_path / "llava"))
    policy = policy_from_llava(tmp_path / "llava", HierMemConfig(window=4, long_term=2, temporal_embedding=False,
                                                                 segment_embedding=False)).eval()  # fmt: skip
    assert policy.config.frame_size == 32
    batch = policy.processor.collate([{"frames": frames(3), "instruction": "go"}])
    with torch.no_grad():
        ours = policy.sequence_logits(batch)
        theirs = stock(input_ids=batch["input_ids"], pixel_values_videos=batch["pixel_values"][None]).logits
    assert (ours - theirs).abs().max().item() < 1e-5
    with pytest.raises(NavmemError, match="no such LLaVA-OneVision directory"):
        policy_from_llava(tmp_path / "nope", HierMemConfig())
