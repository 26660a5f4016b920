"""AstraConfig: every field checked on construction, the valid values in the message; JSON round trip."""

from __future__ import annotations

import json

import pytest

from navmem.errors import NavmemError
from navmem.policies.astra.configuration import AstraConfig, BaseWeights, LMTraining

BAD = {
    "rate": ({"rate": 8}, r"compression rate 8 is not supported; expected one of \(1, 4, 16, 64\)"),
    "rate-text": ({"rate": "16"}, "compression rate '16' is not supported"),
    "rate-bool": ({"rate": True}, "compression rate True"),
    "lm": ({"lm_training": "half"}, "lm_training 'half' is not one of 'full', 'lora', 'frozen'"),
    "frame-size": ({"frame_size": (64, 0)}, "frame_size must be an integer >= 1, got 0"),
    "frame-shape": ({"frame_size": (64, 96, 3)}, r"frame_size must be \(height, width\)"),
    "train-vision": ({"train_vision": "yes"}, "train_vision must be true or false"),
    "lora-rank": ({"lora_rank": 0}, "lora_rank must be an integer >= 1"),
    "lora-dropout": ({"lora_dropout": 1.5}, r"lora_dropout must be in \[0, 1\)"),
    "lora-targets": ({"lora_targets": ()}, "lora_targets must name at least one module"),
    "mean": ({"qwen_image_mean": (0.5, float("nan"), 0.5)}, "qwen_image_mean must be three finite numbers"),
    "std": ({"qwen_image_std": (0.5, 0.0, 0.5)}, "qwen_image_std must be positive"),
    "pixels": ({"min_pixels": 100, "max_pixels": 50}, "max_pixels 50 is below min_pixels 100"),
    "base-seed": ({"base": {"random_seed": -1}}, "random_seed must be an integer >= 0"),
    "base-empty": ({"base": {"vlm": ""}}, "non-empty vlm and backbone sources"),
    "base-unknown": ({"base": {"weights": "x"}}, r"unknown config keys \['weights'\]"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_values_are_refused_on_construction(case):
    kwargs, message = BAD[case]
    with pytest.raises(NavmemError, match=message) as err:
        AstraConfig(**kwargs)
    assert "\n" not in str(err.value)


def test_json_round_trip_and_unknown_keys():
    config = AstraConfig(rate=4, frame_size=(64, 96), lm_training="lora", base=BaseWeights("a", "b", 3))
    assert config.lm_training is LMTraining.LORA
    data = json.loads(json.dumps(config.to_json()))
    assert data["lm_training"] == "lora" and data["base"] == {"vlm": "a", "backbone": "b", "random_seed": 3}
    assert AstraConfig.from_json(data, "x.json") == config
    with pytest.raises(NavmemError, match=r"x.json: unknown config keys \['extra'\]; valid keys: \["):
        AstraConfig.from_json({**data, "extra": {}}, "x.json")
    with pytest.raises(NavmemError, match="x.json: expected a JSON object, got list"):
        AstraConfig.from_json([], "x.json")
    with pytest.raises(NavmemError, match="x.json: .*compression rate 2"):
        AstraConfig.from_json({**data, "rate": 2}, "x.json")
