"""The hiermem policy on a pretrained SigLIP tower by path: its config and weights, its normalisation, frozen by
default, cached features in place of pixels, and every directory it cannot run on refused in one line."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from navmem.errors import NavmemError
from navmem.policies.hiermem.trainable import HierMemTrainConfig, TrainableHierMem, make_processor, resolve_config
from tower_helpers import set_normalisation, write_tower

SMALL = {"hidden_size": 64, "num_layers": 1, "window": 2, "long_term": 3, "image_size": 0}


@pytest.fixture(scope="module")
def tower(tmp_path_factory) -> Path:
    """A random 32 px SigLIP tower (patch 8, 32 wide, 1 layer) in a vision-cpu-style directory."""
    return write_tower(tmp_path_factory.mktemp("tower") / "backbone", seed=5)


def policy_on(tower: Path, **changes) -> TrainableHierMem:
    return TrainableHierMem(HierMemTrainConfig(backbone=str(tower), **{**SMALL, **changes}))


def samples(n: int = 5, size: int = 40) -> list[dict]:
    """Two overlapping histories of one episode, with frame ids, as the imitation loader serves them."""
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 256, size=(size, size, 3), dtype=np.uint8) for _ in range(n)]
    ids = [("ep", i) for i in range(n)]
    return [{"frames": frames[:k], "frame_ids": ids[:k], "instruction": "go to the sofa", "action": k % 4}
            for k in (n - 2, n)]


def test_the_policy_is_built_on_the_towers_own_config_and_weights_and_freezes_it(tower):
    from transformers import AutoModel, SiglipVisionConfig

    trained = policy_on(tower)
    vision = trained.policy.llava.config.vision_config
    own = SiglipVisionConfig.from_pretrained(tower)
    for key in ("hidden_size", "num_hidden_layers", "num_attention_heads", "patch_size", "image_size"):
        assert getattr(vision, key) == getattr(own, key)
    # the weights are the directory's, as transformers itself reads them
    stock = AutoModel.from_pretrained(tower).state_dict()
    mine = trained.policy.llava.model.vision_tower.state_dict()
    assert {k.removeprefix("vision_model.") for k in mine} == {k.removeprefix("vision_model.") for k in stock}
    for name, value in stock.items():
        assert torch.equal(mine.get(name, mine.get(f"vision_model.{name}")), value)
    tower_params = list(trained.policy.llava.model.vision_tower.parameters())
    assert not any(p.requires_grad for p in tower_params)  # frozen, as Move-to-Anything's SigLIP
    assert "vision_tower" not in {g["name"] for g in trained.parameter_groups(1e-3)}
    assert trained.config.image_size == 32 and trained.config.train_vision_tower is False
    assert all(p.requires_grad for p in policy_on(tower, train_vision_tower=True).policy.llava.model.vision_tower
               .parameters())


def test_the_path_and_sha256_are_recorded_and_the_frame_size_follows_the_tower(tower):
    import hashlib

    resolved = resolve_config(HierMemTrainConfig(backbone=str(tower), image_size=0))
    assert resolved.backbone == str(tower.absolute())
    assert resolved.backbone_sha256 == hashlib.sha256((tower / "model.safetensors").read_bytes()).hexdigest()
    assert resolved.image_size == 32
    assert resolve_config(resolved) == resolved  # recording twice changes nothing
    scratch = resolve_config(HierMemTrainConfig(image_size=0))
    assert (scratch.image_size, scratch.train_vision_tower) == (48, True)  # the old random tower, trained


def test_frames_are_normalised_with_the_towers_mean_and_std(tower, tmp_path):
    other = write_tower(tmp_path / "t", seed=5)
    mean, std = [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]
    set_normalisation(other, mean, std)
    processor = make_processor(HierMemTrainConfig(backbone=str(other), **SMALL))
    frame = np.random.default_rng(0).integers(0, 256, size=(32, 32, 3), dtype=np.uint8)
    expected = (frame.astype(np.float32) / 255.0 - np.array(mean, np.float32)) / np.array(std, np.float32)
    got = processor.preprocess([frame])[0].permute(1, 2, 0).numpy()
    assert np.abs(got - expected).max() < 1e-5


class _Cache:
    """A feature store keyed by frame id, as `FeatureCache.lookup` answers."""

    def __init__(self, features: dict) -> None:
        self.features = features

    def lookup(self, keys):
        return torch.stack([self.features[k] for k in keys])


def test_cached_tower_features_give_the_loss_of_pixels(tower):
    trained = policy_on(tower, aux_target_bins=3, aux_semantic_weight=1.0).eval()
    policy, processor = trained.policy, trained.processor
    batch = processor.collate(samples())
    frames = samples()[-1]["frames"]
    with torch.no_grad():
        features = policy.tower_features(processor.preprocess(frames))
        store = _Cache({("ep", i): features[i] for i in range(len(frames))})
        cached = processor.collate(samples(), features=store)
        assert "pixel_values" not in cached and cached["vision_features"].shape == (5, 16, 32)
        pixels_loss, cached_loss = float(policy.loss(batch)), float(policy.loss(cached))
    assert abs(pixels_loss - cached_loss) < 1e-5
    # and it trains: the gradient reaches the projector through the cached features
    policy.train()
    policy.loss(cached).backward()
    assert policy.llava.model.multi_modal_projector.linear_1.weight.grad.abs().sum() > 0
    policy.zero_grad(set_to_none=True)
    with pytest.raises(NavmemError, match="no 'frame_ids'"):
        processor.collate([{k: v for k, v in s.items() if k != "frame_ids"} for s in samples()], features=store)


@pytest.mark.parametrize("size", [24, 48])
def test_a_frame_size_the_tower_cannot_take_is_refused_by_name(tower, size):
    with pytest.raises(NavmemError, match=rf"policy.image_size {size} does not fit the SigLIP tower .*32 px"):
        resolve_config(HierMemTrainConfig(backbone=str(tower), image_size=size))


def test_directories_it_cannot_run_on_are_refused_in_one_line(tower, tmp_path):
    dinov3 = write_tower(tmp_path / "dino", kind="dinov3")
    empty = tmp_path / "empty"
    empty.mkdir()
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "config.json").write_text("{not json")
    (notes / "model.safetensors").write_bytes(b"")
    truncated = write_tower(tmp_path / "cut", seed=5)
    data = (truncated / "model.safetensors").read_bytes()
    (truncated / "model.safetensors").write_bytes(data[: len(data) // 2])
    cases = [(dinov3, r"a dinov3_vit model, but the hiermem policy takes a SigLIP vision tower"),
             (empty, "no config.json, so not a model directory"), (notes, "config.json is not JSON"),
             (tmp_path / "absent", "not a directory"), (truncated, "unreadable tower weights")]
    for directory, words in cases:
        with pytest.raises(NavmemError, match=words) as info:
            TrainableHierMem(HierMemTrainConfig(backbone=str(directory), **SMALL))
        assert "\n" not in str(info.value)


def test_weights_of_another_tower_are_refused_by_name(tower, tmp_path):
    from safetensors.torch import load_file, save_file

    recorded = resolve_config(HierMemTrainConfig(backbone=str(tower), **SMALL))
    other = write_tower(tmp_path / "other", seed=6)
    moved = dataclasses.replace(recorded, backbone=str(other))
    with pytest.raises(NavmemError, match=rf"trained on tower sha256 {recorded.backbone_sha256}, but .* holds sha256"):
        TrainableHierMem(moved)
    # a file with a tensor too many is not that config's tower
    state = load_file(other / "model.safetensors")
    save_file({**state, "extra.weight": torch.zeros(2)}, other / "model.safetensors")
    with pytest.raises(NavmemError, match=r"weights do not fit the SigLIP tower .*unexpected \['extra.weight'\], missing \[\]"):
        TrainableHierMem(HierMemTrainConfig(backbone=str(other), **SMALL))
    with pytest.raises(NavmemError, match="backbone_sha256 is set without a policy.backbone"):
        resolve_config(HierMemTrainConfig(backbone_sha256=recorded.backbone_sha256))
