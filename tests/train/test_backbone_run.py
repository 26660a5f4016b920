"""A run on a tower by path records its absolute path and sha256; a resume after the tower changed is refused."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import pytest
from train_helpers import small_recipe

from navmem.errors import NavmemError
from navmem.policies.toy.modeling import ToyPolicyConfig
from navmem.train.loop import train


@dataclasses.dataclass(frozen=True)
class ToyOnTower(ToyPolicyConfig):
    """The toy policy's config with the two fields a policy on a pretrained tower has (the toy ignores them)."""

    backbone: str = ""
    backbone_sha256: str = ""


def _tower(path: Path, seed: int) -> str:
    from transformers import SiglipVisionConfig

    from navmem.policies.backbone import VisionBackbone

    config = SiglipVisionConfig(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, intermediate_size=32,
                                patch_size=8, image_size=32)
    VisionBackbone.from_config(config, seed=seed).save_pretrained(path)
    return hashlib.sha256((path / "model.safetensors").read_bytes()).hexdigest()


def test_run_records_the_tower_and_refuses_a_resume_on_another(action_data, tmp_path: Path, monkeypatch) -> None:
    first = _tower(tmp_path / "tower", seed=0)
    monkeypatch.chdir(tmp_path)
    base = small_recipe({"steps": 4})
    recipe = dataclasses.replace(base, policy=ToyOnTower(**dataclasses.asdict(base.policy), backbone="tower"))
    train(recipe, tmp_path / "run", data_dir=action_data, progress=False)
    policy = json.loads((tmp_path / "run" / "run.json").read_text())["config"]["policy"]
    assert policy["backbone"] == str(tmp_path / "tower") and policy["backbone_sha256"] == first
    second = _tower(tmp_path / "tower", seed=1)  # another tower under the same path
    with pytest.raises(NavmemError) as err:
        train(recipe, tmp_path / "run", data_dir=action_data, progress=False)
    message = str(err.value)
    assert f'differs in policy.backbone_sha256 ("{first}" -> "{second}")' in message and "\n" not in message
