"""`navmem bench probe`: tiny saved towers of both families probed on 32 px views, and its bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from navmem.bench.probe import print_table
from navmem.cli.main import main

SMALL = ["--size", "32", "--frames", "24", "--fit-frames", "24", "--houses", "0:10", "--bootstrap", "20", "--json"]


def _tower(tmp_path: Path, family: str, seed: int) -> Path:
    import transformers as tf

    from navmem.policies.backbone import VisionBackbone

    shape = dict(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, intermediate_size=32, patch_size=8,
                 image_size=32)
    config = tf.DINOv3ViTConfig(num_register_tokens=0, **shape) if family == "dinov3" else tf.SiglipVisionConfig(**shape)
    path = tmp_path / family
    VisionBackbone.from_config(config, seed=seed).save_pretrained(path)
    return path


def _probe(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, list[dict]]:
    rc = main(["bench", "probe", *argv])
    return rc, [json.loads(line) for line in capsys.readouterr().out.splitlines()]


@pytest.mark.parametrize("family", ["dinov3", "siglip"])
def test_probe_prints_both_towers_and_a_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                family: str) -> None:
    rc, lines = _probe(capsys, "--backbone", str(_tower(tmp_path, family, seed=7)), *SMALL)
    pre, rnd, summary = lines
    assert rc == 1 and summary["summary"] is True and summary["pass"] is False  # a random tower misses the targets
    assert (pre["tower"], rnd["tower"], rnd["init_seed"]) == ("pretrained", "random", 0)
    assert pre["test_frames"] == 24 and pre["test_houses"] == 2 and pre["fit_houses"] == 8 and pre["grid"] == [4, 4]
    for line in (pre, rnd):
        for key in ("patch_acc", "inview_auc", "depth_absrel"):
            lo, hi = line[f"{key}_ci"]
            assert 0 <= lo <= hi and 0 <= line[key]
        assert 0 < line["majority_acc"] <= 1 and line["n_categories"] == len(line["categories"]) > 0
    assert summary["diff"]["patch_acc"] == pytest.approx(pre["patch_acc"] - rnd["patch_acc"], abs=2e-4)
    print_table(lines[:2], summary)  # the view without --json shows the same figures
    table = capsys.readouterr().out
    assert f"patch acc {rnd['patch_acc']:.3f}" in table and table.rstrip().endswith("FAIL")


def test_a_tower_probed_against_its_own_init_differs_by_nothing(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    # The random floor is from_config(config.json, seed=--seed): the very tower saved from that seed.
    rc, (pre, rnd, summary) = _probe(capsys, "--backbone", str(_tower(tmp_path, "dinov3", seed=3)), *SMALL,
                                     "--seed", "3")
    assert summary["diff"] == {"patch_acc": 0.0, "inview_auc": 0.0, "depth_absrel": 0.0}
    assert summary["diff_ci"] == {k: [0.0, 0.0] for k in summary["diff"]} and summary["checks"]["beats_random"] is False


def _bert(tmp_path: Path) -> Path:
    import transformers as tf

    config = tf.BertConfig(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, intermediate_size=32)
    tf.BertModel(config).save_pretrained(tmp_path / "bert")
    return tmp_path / "bert"


def _truncated(tmp_path: Path) -> Path:
    path = _tower(tmp_path, "dinov3", seed=0)
    weights = path / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-100])
    return path


@pytest.mark.parametrize(("make", "extra", "message"), [
    (lambda t: t / "absent", [], "not a directory"),
    (lambda t: t, [], "no config.json, not a model directory"),
    (_bert, [], "backbone model_type 'bert' is not supported"),
    (_truncated, [], "cannot load backbone weights"),
    (lambda t: _tower(t, "siglip", 0), ["--size", "36"], "--size 36,36: not divisible by the backbone's patch size 8"),
    (lambda t: _tower(t, "siglip", 0), ["--houses", "0:4"], "holds 4 train and 0 val_unseen houses"),
    (lambda t: _tower(t, "siglip", 0), ["--size", "32,x"], "--size '32,x': expected H,W or N"),
])  # fmt: skip
def test_bad_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], make, extra, message) -> None:
    backbone = str(make(tmp_path))
    capsys.readouterr()
    assert main(["bench", "probe", "--backbone", backbone, *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
