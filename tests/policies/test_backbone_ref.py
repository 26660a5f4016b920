"""`policy.backbone=DIR`: a tower directory's family, sizes and content hash, and the one-line refusals."""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path

import pytest

from navmem.errors import NavmemError
from navmem.policies.backbone_ref import backbone_info, check_backbone, resolve_backbone

SIGLIP = ("siglip_vision_model",)
HIERMEM = "the hiermem policy takes a SigLIP vision tower"


def tower(path: Path, family: str = "siglip", seed: int = 0) -> Path:
    """A tiny saved tower of `family` (a stock HF model directory), seeded."""
    import transformers as tf

    from navmem.policies.backbone import VisionBackbone

    shape = dict(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, intermediate_size=32, patch_size=8,
                 image_size=32)
    config = tf.DINOv3ViTConfig(num_register_tokens=0, **shape) if family == "dinov3" else tf.SiglipVisionConfig(**shape)
    VisionBackbone.from_config(config, seed=seed).save_pretrained(path)
    return path


def _sha(path: Path) -> str:
    return hashlib.sha256((path / "model.safetensors").read_bytes()).hexdigest()


@dataclasses.dataclass(frozen=True)
class WithTower:
    width: int = 8
    backbone: str = ""
    backbone_sha256: str = ""


def test_info_of_a_tower(tmp_path: Path) -> None:
    path = tower(tmp_path / "siglip")
    info = backbone_info(path, SIGLIP, HIERMEM)
    assert info == {"model_type": "siglip_vision_model", "image_size": 32, "patch_size": 8, "hidden_size": 16,
                    "sha256": _sha(path)}


def test_wrong_family_is_one_line_naming_path_and_expectation(tmp_path: Path) -> None:
    path = tower(tmp_path / "dino", "dinov3")
    with pytest.raises(NavmemError) as err:
        backbone_info(path, SIGLIP, HIERMEM)
    assert str(err.value) == (f"policy.backbone {path}: a dinov3_vit model, but the hiermem policy takes a SigLIP "
                              "vision tower (siglip_vision_model)")


@pytest.mark.parametrize("make,message", [
    (lambda p: p, "not a directory"),
    (lambda p: (p.write_text("x"), p)[1], "not a directory"),
    (lambda p: (p.mkdir(), p)[1], "no config.json, so not a model directory"),
    (lambda p: (p.mkdir(), (p / "config.json").write_text("{nope"), p)[2], "config.json is not JSON"),
    (lambda p: (p.mkdir(), (p / "config.json").write_text('{"model_type": "siglip_vision_model"}'), p)[2],
     "config.json lacks image_size, patch_size, hidden_size"),
], ids=["missing", "file", "empty-dir", "bad-json", "no-sizes"])
def test_not_a_model_directory_is_one_line(tmp_path: Path, make, message) -> None:
    path = make(tmp_path / "x")
    with pytest.raises(NavmemError) as err:
        backbone_info(path, SIGLIP, HIERMEM)
    text = str(err.value)
    assert text.startswith(f"policy.backbone {path}: ") and message in text and "\n" not in text
    assert "SigLIP vision tower (siglip_vision_model)" in text


def test_config_without_weights_is_refused(tmp_path: Path) -> None:
    path = tower(tmp_path / "siglip")
    (path / "model.safetensors").unlink()
    with pytest.raises(NavmemError, match=r"no model\.safetensors beside config\.json"):
        backbone_info(path, SIGLIP, HIERMEM)


def test_resolve_makes_the_path_absolute_and_records_the_sha(tmp_path: Path, monkeypatch) -> None:
    tower(tmp_path / "t")
    monkeypatch.chdir(tmp_path)
    resolved = resolve_backbone(WithTower(backbone="t"))
    assert resolved == WithTower(backbone=os.path.join(str(tmp_path), "t"), backbone_sha256=_sha(tmp_path / "t"))
    assert resolve_backbone(resolved) == resolved  # idempotent: a resumed run resolves to the same config


def test_resolve_refuses_a_recorded_sha_of_another_tower(tmp_path: Path) -> None:
    path = tower(tmp_path / "t")
    with pytest.raises(NavmemError) as err:
        resolve_backbone(WithTower(backbone=str(path), backbone_sha256="0" * 64))
    assert f"trained on tower sha256 {'0' * 64}, but {path} holds sha256 {_sha(path)}" in str(err.value)


@pytest.mark.parametrize("config", [WithTower(), WithTower(backbone="facebook/dinov3-vitb16-pretrain-lvd1689m"),
                                    {"backbone": "t"}], ids=["empty", "hub-id", "not-a-dataclass"])
def test_resolve_leaves_what_has_no_local_tower(tmp_path: Path, monkeypatch, config) -> None:
    tower(tmp_path / "t")
    monkeypatch.chdir(tmp_path)
    assert resolve_backbone(config) is config


def test_resolve_leaves_configs_without_the_fields(tmp_path: Path) -> None:
    @dataclasses.dataclass(frozen=True)
    class Plain:
        backbone: str = ""

    config = Plain(backbone=str(tower(tmp_path / "t")))
    assert resolve_backbone(config) is config


def test_check_refuses_another_tower_under_the_recorded_path(tmp_path: Path) -> None:
    path = tower(tmp_path / "t", seed=0)
    recorded = _sha(path)
    assert check_backbone(path, recorded) == recorded
    assert check_backbone(tmp_path / "anything", "") == ""  # nothing recorded, nothing to check
    tower(path, seed=1)  # another tower written over the same directory
    with pytest.raises(NavmemError) as err:
        check_backbone(path, recorded)
    assert str(err.value) == (f"policy.backbone {path}: trained on tower sha256 {recorded}, but {path} holds sha256 "
                              f"{_sha(path)}; give the tower it was trained on")
    with pytest.raises(NavmemError, match=f"no model.safetensors there, but the policy was trained on the tower of "
                                          f"sha256 {recorded}"):
        check_backbone(tmp_path / "gone", recorded)
