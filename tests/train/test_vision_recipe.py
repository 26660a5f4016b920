"""`navmem train vision-cpu`: a tiny tower of each kind trains, checkpoints, resumes after kill -9, and
leaves RUN/backbone/, a stock Hugging Face directory that loads without navmem and gives navmem's features."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import pytest
import torch

from navmem.cli.main import main

# 1 layer, 32 px, patch 8: a step is milliseconds on one shared core
POLICY = {"image_size": 32, "patch_size": 8, "hidden_size": 32, "num_hidden_layers": 1, "num_attention_heads": 2,
          "intermediate_size": 64}
DATA = {"houses": "0:5", "frames_per_house": 6, "val_frames_per_house": 4}  # houses 0-3 train, 4 val_unseen
TRAIN = {"steps": 4, "batch_size": 8, "warmup_steps": 1, "checkpoint_every": 2, "eval_every": 2, "eval_batches": 1}


def tiny_recipe(kind: str, **train):
    """The vision-cpu recipe at test sizes."""
    from navmem.train.recipes.vision_cpu import RECIPE

    s = RECIPE.sections()
    s["policy"] = dataclasses.replace(s["policy"], kind=kind, **POLICY)
    s["data"] = dataclasses.replace(s["data"], **DATA)
    s["train"] = dataclasses.replace(s["train"], **{**TRAIN, **train})
    return RECIPE.with_sections(s)


def cli_sets(kind: str, **train) -> list[str]:
    items = [f"policy.kind={kind}"] + [f"policy.{k}={v}" for k, v in POLICY.items()]
    items += [f"data.{k}={v}" for k, v in DATA.items()] + [f"train.{k}={v}" for k, v in {**TRAIN, **train}.items()]
    return [a for item in items for a in ("--set", item)]


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """A vision dataset of houses 0-4 (both splits) at the tiny size, shared by the runs here."""
    from navmem.data.generation import generate_dataset
    from navmem.data.pipelines.vision import VisionConfig
    from navmem.scene.splits import parse_houses

    root = tmp_path_factory.mktemp("vision-frames") / "views"
    config = VisionConfig(sizes=str(POLICY["image_size"]), views_per_house=DATA["frames_per_house"], split="all")
    generate_dataset("vision", parse_houses(DATA["houses"]), config, root, progress=False)
    return root


@pytest.fixture(scope="module", params=["dinov3", "siglip"])
def run(request, frames, tmp_path_factory):
    """A finished tiny run of each tower kind."""
    from navmem.train.loop import train

    out = tmp_path_factory.mktemp(f"vision-{request.param}") / "run"
    result = train(tiny_recipe(request.param), out, data_dir=frames, progress=False)
    assert result.step == TRAIN["steps"]
    return request.param, out


def test_without_data_it_generates_train_views_to_train_on_and_val_unseen_ones_to_hold_out(tmp_path):
    from navmem.scene.splits import split_of
    from navmem.train.recipes.vision_cpu import build_data

    recipe = tiny_recipe("dinov3")
    bundle = build_data(recipe.data, recipe.policy, None, tmp_path / "data")
    assert len(bundle.train) == 4 * DATA["frames_per_house"] and len(bundle.val) == DATA["val_frames_per_house"]
    for views, split in ((bundle.train, "train"), (bundle.val, "val_unseen")):
        assert {split_of(s) for s in views.frames.dataset.episodes.column("scene_id").to_pylist()} == {split}
    batch = bundle.collate([bundle.train[0], bundle.train[1]])
    assert batch["frames"].shape == (2, 3, 32, 32) and batch["category"].shape == (2, 32, 32)
    assert bundle.sources == (str(tmp_path / "data" / "train"), str(tmp_path / "data" / "val_unseen"))


def test_flip_moves_frames_and_labels_together():
    from navmem.policies.vision.configuration import VisionPretrainConfig
    from navmem.policies.vision.modeling import VisionPretrainer

    policy = VisionPretrainer(VisionPretrainConfig(**POLICY)).train()
    frames = torch.rand(16, 3, 32, 32)
    batch = {"frames": frames, "category": (frames[:, 0] * 50).long(), "depth": frames[:, 1] + 1}
    torch.manual_seed(0)
    f, c, d = policy._augment(batch)
    flipped = (f != frames).flatten(1).any(1)
    assert 0 < int(flipped.sum()) < 16
    assert torch.equal(c, (f[:, 0] * 50).long()) and torch.equal(d, f[:, 1] + 1)
    policy.eval()  # held-out losses see the frames as rendered
    assert torch.equal(policy._augment(batch)[0], frames)


def test_the_backbone_is_a_stock_hf_directory_with_navmems_features(run, tmp_path):
    """AutoModel in a fresh interpreter (no navmem import) gives the features of navmem's own forward."""
    from navmem.policies.backbone import VisionBackbone
    from navmem.policies.loading import load_policy
    from navmem.policies.vision.export import weights_sha256

    kind, out = run
    backbone = out / "backbone"
    record = json.loads((backbone / "navmem.json").read_text())
    assert record["sha256"] == weights_sha256(backbone) and record["kind"] == kind and record["step"] == 4
    pre = json.loads((backbone / "preprocessor_config.json").read_text())
    assert pre["size"] == {"height": 32, "width": 32} and len(pre["image_mean"]) == 3
    frames = torch.rand(3, 3, 32, 32, generator=torch.Generator().manual_seed(1))
    torch.save(frames, tmp_path / "frames.pt")
    script = f"""
import json, sys, torch
from transformers import AutoModel
assert not any(m.startswith("navmem") for m in sys.modules)
model = AutoModel.from_pretrained({str(backbone)!r}).eval()
pre = json.load(open({str(backbone / "preprocessor_config.json")!r}))
x = torch.load({str(tmp_path / "frames.pt")!r})
x = (x - torch.tensor(pre["image_mean"]).view(1, 3, 1, 1)) / torch.tensor(pre["image_std"]).view(1, 3, 1, 1)
with torch.no_grad():
    tokens = model(pixel_values=x).last_hidden_state
torch.save(tokens[:, tokens.shape[1] - 16:], {str(tmp_path / "hf.pt")!r})
print(type(model).__name__)
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == {"dinov3": "DINOv3ViTModel", "siglip": "SiglipVisionModel"}[kind]
    hf = torch.load(tmp_path / "hf.pt")
    policy = load_policy(out)  # the run's latest checkpoint, through the one loader
    with torch.no_grad():
        ours = policy.features(frames)
        by_path = VisionBackbone.from_pretrained(backbone)(frames).flatten(2).transpose(1, 2)
    assert float((hf - ours).abs().max()) < 1e-6 and float((by_path - ours).abs().max()) < 1e-6


def test_a_rerun_heals_a_backbone_lost_after_the_last_checkpoint(run, frames):
    """Killed between the last checkpoint and its export: the same command, with nothing left to train, writes it."""
    import shutil

    from navmem.train.loop import train

    kind, out = run
    before = (out / "backbone" / "model.safetensors").read_bytes()
    shutil.rmtree(out / "backbone")
    result = train(tiny_recipe(kind), out, data_dir=frames, progress=False)
    assert result.stopped == "already finished"
    assert (out / "backbone" / "model.safetensors").read_bytes() == before


def test_kill_9_then_the_same_command_resumes_bit_equal(frames, tmp_path):
    import signal
    import time

    from train_helpers import subprocess_env

    from navmem.train.loop import train
    from navmem.train.report import read_metrics

    steps = {"steps": 8, "eval_every": 0}
    reference = tmp_path / "reference"
    train(tiny_recipe("dinov3", **steps), reference, data_dir=frames, progress=False)

    def last(run):
        rows = [r for r in read_metrics(run / "metrics.jsonl") if "loss" in r] if (run / "metrics.jsonl").exists() else []
        return rows[-1]["step"] if rows else 0

    run = tmp_path / "run"
    command = [sys.executable, "-m", "navmem.cli.main", "train", "vision-cpu", "--out", str(run), "--data", str(frames),
               "--quiet", *cli_sets("dinov3", **steps)]
    proc = subprocess.Popen(command, env=subprocess_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while last(run) < 3 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert proc.poll() is None, f"the run ended before its kill: {proc.stderr.read().decode()[-500:]}"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert last(run) < 8
    finish = subprocess.run(command, env=subprocess_env(), capture_output=True, text=True, timeout=120)
    assert finish.returncode == 0, finish.stderr[-2000:]
    assert "resumed from step" in finish.stdout and "finished at step 8" in finish.stdout
    a = (reference / "backbone" / "model.safetensors").read_bytes()
    assert (run / "backbone" / "model.safetensors").read_bytes() == a
    assert not [p for p in run.iterdir() if p.name.startswith(".backbone")]  # no temporary left behind


@pytest.mark.parametrize("setting,words", [
    ("policy.kind=vit", ["policy.kind=vit", "dinov3", "siglip"]),
    ("policy.image_size=30", ["policy.image_size 30 is not divisible by policy.patch_size 16"]),
    ("policy.image_height=36", ["policy.image_height 36 is not divisible by policy.patch_size 16"]),
])
def test_bad_settings_are_one_line_and_write_nothing(setting, words, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "vision-cpu", "--out", str(run), "--quiet", "--set", setting]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("navmem train: error: ")
    assert all(w in err for w in words), err
    assert not run.exists()


def test_the_recipe_is_listed_naming_both_papers_towers(capsys):
    assert main(["train", "--list"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("vision-cpu"))
    assert "AstraNav-Memory" in line and "Move-to-Anything" in line and "not built" not in line


def test_a_dinov3_tower_trains_on_frames_taller_than_wide_and_records_their_size(tmp_path):
    """AstraNav-Memory's frames keep 720x640's aspect: the DINOv3 tower (RoPE positions) trains at H x W."""
    from navmem.bench.probe import trained_size
    from navmem.data.generation import generate_dataset
    from navmem.data.pipelines.vision import VisionConfig
    from navmem.policies.backbone import VisionBackbone
    from navmem.scene.splits import parse_houses
    from navmem.train.loop import train

    views = tmp_path / "views"
    generate_dataset("vision", parse_houses("0:2"), VisionConfig(sizes="40x32", views_per_house=8), views, progress=False)
    recipe = tiny_recipe("dinov3", steps=2, checkpoint_every=2, eval_every=2)
    s = recipe.sections()
    s["policy"] = dataclasses.replace(s["policy"], image_height=40)
    out = tmp_path / "run"
    assert train(recipe.with_sections(s), out, data_dir=views, progress=False).step == 2
    assert trained_size(out / "backbone") == (40, 32)
    assert json.loads((out / "backbone" / "navmem.json").read_text())["frame_size"] == [40, 32]
    tower = VisionBackbone.from_pretrained(out / "backbone")
    assert tuple(tower(torch.rand(1, 3, 40, 32)).shape) == (1, 32, 5, 4)


def test_a_siglip_tower_refuses_frames_that_are_not_square():
    from navmem.errors import NavmemError
    from navmem.policies.vision.configuration import VisionPretrainConfig

    with pytest.raises(NavmemError, match="square position embeddings"):
        VisionPretrainConfig(kind="siglip", image_size=32, image_height=40, patch_size=8)


@pytest.mark.parametrize("kind,sets,size", [
    ("dinov3", {}, (208, 176, 16)),  # half astra-cpu's 400 x 352
    ("siglip", {}, (96, 96, 8)),
    ("dinov3", {"image_size": 96}, (96, 96, 16)),  # a width alone: square
    ("dinov3", {"image_size": 96, "image_height": 112, "patch_size": 8}, (112, 96, 8)),
])
def test_each_kind_fills_its_frame_size_and_patch_where_none_is_set(kind, sets, size):
    from navmem.policies.vision.configuration import VisionPretrainConfig

    config = VisionPretrainConfig(kind=kind, **sets).resolved()
    assert (*config.frame_size, config.patch_size) == size
    assert config.resolved() == config  # resolving twice changes nothing


def test_sincos_positions_match_a_hand_computation_and_start_a_siglip_table():
    import math

    from navmem.errors import NavmemError
    from navmem.policies.vision.configuration import VisionPretrainConfig
    from navmem.policies.vision.modeling import VisionPretrainer, sincos_positions

    # width 8: two frequencies (1 and 1/100) per axis; patch (r, c) row-major
    want = [[math.sin(r * w) for w in (1.0, 0.01)] + [math.cos(r * w) for w in (1.0, 0.01)]
            + [math.sin(c * w) for w in (1.0, 0.01)] + [math.cos(c * w) for w in (1.0, 0.01)]
            for r in range(3) for c in range(3)]
    assert torch.allclose(sincos_positions(3, 8), torch.tensor(want), atol=1e-6)
    config = VisionPretrainConfig(kind="siglip", image_size=32, patch_size=8, hidden_size=32, num_hidden_layers=1,
                                  num_attention_heads=2, intermediate_size=64, position_init="sincos")
    table = VisionPretrainer(config).backbone.model.embeddings.position_embedding.weight
    assert table.requires_grad and torch.equal(table.detach(), sincos_positions(4, 32))
    with pytest.raises(NavmemError, match="position_init"):
        VisionPretrainConfig(kind="dinov3", position_init="sincos")
