"""Astra checkpoints: trainable weights + config.json round trips, atomic replacement, one-line refusals."""

from __future__ import annotations

import json

import pytest
import torch

from navmem.errors import NavmemError
from navmem.policies import factory
from navmem.policies.astra.checkpoint import CONFIG_FILE, WEIGHTS_FILE, load_checkpoint, save_checkpoint
from navmem.policies.astra.prompt import build_navigation_prompt
from navmem.policies.astra.tiny import tiny_navigator, tiny_tokenizer


def _logits(nav, tok, frames):
    h, w = frames.shape[-2:]
    poses = [((0.5 * i, 0.0, -0.25 * i), 0.1 * i) for i in range(frames.shape[0])]
    prompt = build_navigation_prompt(tok, "find the sofa", poses, nav.tokens_per_frame(h, w))
    with torch.no_grad():
        return nav(prompt.input_ids[None], frames).logits


def _perturb(nav, pattern: str) -> None:
    """Make trained-looking weights: LoRA's B starts at zero, BatchNorm statistics at 0/1."""
    with torch.no_grad():
        for name, p in nav.named_parameters():
            if pattern in name:
                p.normal_(0, 0.02)
        if nav.compressor is not None:
            for name, b in nav.compressor.named_buffers():
                if name.endswith("running_mean"):
                    b.normal_(0, 0.1)


@pytest.mark.parametrize("rate,lm", [(16, "full"), (4, "lora"), (1, "full"), (16, "frozen")])
def test_save_then_load_gives_identical_logits(tmp_path, tok, frames_of, rate, lm):
    nav = tiny_navigator(rate=rate, seed=5, lm_training=lm)
    _perturb(nav, "lora_B" if lm == "lora" else "compressor.")
    nav.eval()
    frames = frames_of(2, 64, 96, seed=rate)
    before = _logits(nav, tok, frames)
    save_checkpoint(nav, tmp_path / "ckpt")
    meta = json.loads((tmp_path / "ckpt" / CONFIG_FILE).read_text())
    assert meta["policy"] == "astra" and meta["config"]["rate"] == rate and meta["config"]["lm_training"] == lm
    loaded = factory.load_checkpoint(tmp_path / "ckpt")
    assert torch.equal(before, _logits(loaded, tok, frames))
    assert loaded.rate == rate and loaded.config == nav.config
    assert loaded.tokenizer is not None and len(loaded.tokenizer) == len(nav.tokenizer)


def test_only_trainable_weights_are_saved(tmp_path):
    from safetensors.torch import load_file

    frozen = tiny_navigator(rate=16, seed=1, lm_training="frozen")
    save_checkpoint(frozen, tmp_path / "frozen")
    keys = set(load_file(str(tmp_path / "frozen" / WEIGHTS_FILE)))
    assert keys and all(k.startswith("compressor.") for k in keys)
    assert any(k.endswith("running_var") for k in keys)  # BatchNorm statistics are state, not parameters
    lora = tiny_navigator(rate=16, seed=1, lm_training="lora")
    save_checkpoint(lora, tmp_path / "lora")
    keys = set(load_file(str(tmp_path / "lora" / WEIGHTS_FILE)))
    assert {k for k in keys if k.startswith("vlm.")} and all("lora_" in k for k in keys if k.startswith("vlm."))


def test_a_trained_vision_tower_round_trips(tmp_path, tok, frames_of):
    nav = tiny_navigator(rate=16, seed=6, lm_training="frozen")
    nav.configure_training("frozen", train_vision=True)
    _perturb(nav, "vlm.model.visual.merger.")
    frames = frames_of(1, 64, 96)
    before = _logits(nav.eval(), tok, frames)
    save_checkpoint(nav, tmp_path / "ckpt")
    loaded = load_checkpoint(tmp_path / "ckpt")
    assert loaded.config.train_vision and torch.equal(before, _logits(loaded, tok, frames))


def test_a_base_from_stock_checkpoint_directories(tmp_path, tok, frames_of):
    """from_base on saved stock Qwen2.5-VL and backbone directories; the checkpoint reloads them from there."""
    from navmem.policies.astra.configuration import AstraConfig, BaseWeights
    from navmem.policies.astra.modeling import QwenNavigator

    stock = tiny_navigator(rate=4, seed=8)
    stock.vlm.save_pretrained(tmp_path / "qwen")
    stock.backbone.save_pretrained(tmp_path / "dino")
    config = AstraConfig(rate=4, lm_training="frozen", base=BaseWeights(str(tmp_path / "qwen"), str(tmp_path / "dino")))
    nav = QwenNavigator.from_base(config, seed=3).eval()
    assert torch.equal(nav.vlm.lm_head.weight, stock.vlm.lm_head.weight)
    frames = frames_of(1, 64, 64)
    before = _logits(nav, tok, frames)
    save_checkpoint(nav, tmp_path / "ckpt")
    assert load_checkpoint(tmp_path / "ckpt").config.base.vlm == str(tmp_path / "qwen")
    assert torch.equal(before, _logits(load_checkpoint(tmp_path / "ckpt"), tok, frames))
    with pytest.raises(NavmemError, match="cannot load Qwen2.5-VL from"):
        QwenNavigator.from_base(AstraConfig(rate=4, base=BaseWeights(str(tmp_path / "nothing"), str(tmp_path / "dino"))))


def test_saving_again_replaces_the_checkpoint_and_leaves_nothing_else(tmp_path):
    save_checkpoint(tiny_navigator(rate=4, seed=1), tmp_path / "ckpt")
    nav = tiny_navigator(rate=16, seed=2)
    factory.save_checkpoint(nav, tmp_path / "ckpt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]
    assert load_checkpoint(tmp_path / "ckpt").rate == 16


def test_a_grown_vocabulary_is_kept(tmp_path, frames_of):
    nav = tiny_navigator(rate=4, seed=3, lm_training="frozen")
    bigger = tiny_tokenizer()
    vocab = nav.vlm.config.get_text_config().vocab_size
    bigger.add_tokens([f"<extra_{i}>" for i in range(vocab - len(bigger) + 5)])
    nav.fit_tokenizer(bigger)
    frames = frames_of(1, 64, 64)
    before = _logits(nav.eval(), bigger, frames)
    save_checkpoint(nav, tmp_path / "ckpt")
    loaded = load_checkpoint(tmp_path / "ckpt")
    assert loaded.vlm.get_input_embeddings().weight.shape == nav.vlm.get_input_embeddings().weight.shape
    assert torch.equal(before, _logits(loaded, bigger, frames))


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    path = tmp_path_factory.mktemp("astra") / "ckpt"
    save_checkpoint(tiny_navigator(rate=4, seed=1), path)
    return path


def _copy(saved, tmp_path):
    import shutil

    shutil.copytree(saved, tmp_path / "c")
    return tmp_path / "c"


def _edit_config(path, edit) -> None:
    meta = json.loads((path / CONFIG_FILE).read_text())
    edit(meta)
    (path / CONFIG_FILE).write_text(json.dumps(meta))


BAD_CHECKPOINTS = {
    "missing-dir": (lambda p: p.rename(p.parent / "gone"), "no such directory"),
    "no-config": (lambda p: (p / CONFIG_FILE).unlink(), "no config.json"),
    "config-not-json": (lambda p: (p / CONFIG_FILE).write_text("{not json"), "not valid JSON"),
    "config-not-object": (lambda p: (p / CONFIG_FILE).write_text("[1, 2]"), "expected a JSON object"),
    "other-policy": (lambda p: _edit_config(p, lambda m: m.update(policy="hiermem")), "policy 'hiermem', not 'astra'"),
    "unknown-top-key": (lambda p: _edit_config(p, lambda m: m.update(colour="red")), r"unknown config keys \['colour'\]"),
    "unknown-config-key": (
        lambda p: _edit_config(p, lambda m: m["config"].update(extra={})), r"unknown config keys \['extra'\]"
    ),
    "bad-rate": (lambda p: _edit_config(p, lambda m: m["config"].update(rate=8)), r"rate 8 .*\(1, 4, 16, 64\)"),
    "bad-lm-training": (
        lambda p: _edit_config(p, lambda m: m["config"].update(lm_training="half")), "'full', 'lora', 'frozen'"
    ),
    "other-format": (lambda p: _edit_config(p, lambda m: m.update(format_version=1)), "format_version 1"),
    "no-weights": (lambda p: (p / WEIGHTS_FILE).unlink(), "no model.safetensors"),
    "truncated-weights": (
        lambda p: (p / WEIGHTS_FILE).write_bytes((p / WEIGHTS_FILE).read_bytes()[:200]), "not a readable safetensors"
    ),
    "garbage-weights": (lambda p: (p / WEIGHTS_FILE).write_bytes(b"\x00" * 64), "not a readable safetensors"),
    "other-rate-weights": (lambda p: _edit_config(p, lambda m: m["config"].update(rate=16)), "weights do not fit"),
}


@pytest.mark.parametrize("case", sorted(BAD_CHECKPOINTS))
def test_bad_checkpoints_are_one_line_errors(saved, tmp_path, case):
    path = _copy(saved, tmp_path)
    damage, message = BAD_CHECKPOINTS[case]
    damage(path)
    loader = load_checkpoint if case == "other-policy" else factory.load_checkpoint
    with pytest.raises(NavmemError, match=message) as err:
        loader(path)
    assert "\n" not in str(err.value)


def test_factory_dispatches_on_the_recorded_policy(saved, tmp_path):
    assert factory.recorded_policy(saved) == "astra"
    path = _copy(saved, tmp_path)
    _edit_config(path, lambda m: m.update(policy="teleporter"))
    with pytest.raises(NavmemError, match="'teleporter' is not one of: astra, hiermem"):
        factory.load_checkpoint(path)
    with pytest.raises(NavmemError, match="is a 'astra' policy, not 'hiermem'"):
        factory.load_checkpoint(saved, policy="hiermem")
    with pytest.raises(NavmemError, match="unknown policy 'nope'"):
        factory.load_checkpoint(saved, policy="nope")
    with pytest.raises(NavmemError, match="not a policy of a known family"):
        factory.save_checkpoint(torch.nn.Linear(2, 2), tmp_path / "x")


def test_saving_refuses_to_replace_what_is_not_a_checkpoint(tmp_path):
    nav = tiny_navigator(rate=4, seed=1)
    (tmp_path / "file").write_text("keep me")
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("keep me")
    for target in ("file", "notes"):
        with pytest.raises(NavmemError, match="not a checkpoint directory"):
            save_checkpoint(nav, tmp_path / target)
    assert (tmp_path / "file").read_text() == "keep me" and (tmp_path / "notes" / "a.txt").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "notes"]
