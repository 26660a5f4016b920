"""astra-cpu on a pretrained DINOv3 tower by directory: the run records the tower (path and sha256), caches its
features beside the data (equal to recomputed ones), evaluates from the checkpoint, and refuses another tower,
a tower of another family or patch, and a directory that is no model, each in one line."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from navmem.errors import NavmemError

DATA = {"houses": "3:5", "frontier_episodes_per_house": 1, "lifelong_houses": "3:5", "lifelong_memory_lengths": "8",
        "memory": 6, "bank_every": 2, "max_frontiers": 3, "chunk": 3, "workers": 1, "eval_per_house": 0}
POLICY = {"frame_height": 64, "frame_width": 64, "hidden_size": 64, "intermediate_size": 128, "num_hidden_layers": 2}
TRAIN = {"steps": 2, "batch_size": 1, "warmup_steps": 1, "checkpoint_every": 2, "eval_every": 0, "eval_batches": 1,
         "keep_checkpoints": 1}


def make_tower(path: Path, kind: str = "dinov3", patch: int = 16, seed: int = 0) -> Path:
    """A tiny random tower written as a vision run writes RUN/backbone (`export_backbone`)."""
    from transformers import DINOv3ViTConfig, SiglipVisionConfig

    from navmem.policies.backbone import VisionBackbone
    from navmem.policies.vision.configuration import VisionPretrainConfig
    from navmem.policies.vision.export import export_backbone

    sizes = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2, image_size=64,
                 patch_size=patch)
    hf = DINOv3ViTConfig(num_register_tokens=0, **sizes) if kind == "dinov3" else SiglipVisionConfig(**sizes)
    config = VisionPretrainConfig(kind=kind, **sizes)
    export_backbone(SimpleNamespace(config=config, backbone=VisionBackbone.from_config(hf, seed=seed)), path)
    return path


def recipe_on(tower: Path | str, **data):
    """astra-cpu at test sizes on `tower`."""
    from navmem.train.recipes.astra_cpu import RECIPE

    s = RECIPE.sections()
    s["data"] = dataclasses.replace(s["data"], **{**DATA, **data})
    s["policy"] = dataclasses.replace(s["policy"], **POLICY, backbone=str(tower))
    s["train"] = dataclasses.replace(s["train"], **TRAIN)
    return RECIPE.with_sections(s)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> SimpleNamespace:
    from navmem.train.loop import train

    root = tmp_path_factory.mktemp("astra-tower")
    tower = make_tower(root / "tower")
    torch.set_num_threads(1)
    result = train(recipe_on(tower), root / "run", progress=False)
    assert result.step == 2 and result.stopped == "finished"
    return SimpleNamespace(root=root, tower=tower, run=root / "run")


def test_the_run_records_its_tower_and_caches_its_features_beside_the_data(run):
    from navmem.policies.vision.export import weights_sha256

    sha = weights_sha256(run.tower)
    recorded = json.loads((run.run / "run.json").read_text())["config"]["policy"]
    saved = json.loads((run.run / "checkpoints" / "latest" / "pretrained_model" / "config.json").read_text())["config"]
    for config in (recorded, saved):
        assert (config["backbone"], config["backbone_sha256"]) == (str(run.tower.resolve()), sha)
    for name in ("frontier", "lifelong"):
        manifests = list((run.run / "data" / name / "features").glob("*/manifest.json"))
        assert len(manifests) == 1 and json.loads(manifests[0].read_text())["spec"]["backbone_sha256"] == sha


def test_cached_features_equal_recomputed_ones_over_exactly_the_samples_frames(run):
    """Every frame a decision sample shows is cached, and nothing else; each equals the tower on that frame."""
    from navmem.data.loaders.samples import load_frames
    from navmem.data.store.dataset import open_dataset
    from navmem.policies.backbone import VisionBackbone

    recipe = recipe_on(run.tower)
    policy = dataclasses.replace(recipe.policy, backbone=str(run.tower.resolve()))
    bundle = recipe.build_data(recipe.data, policy, run.run / "data", run.run / "data")
    sources = bundle.collate.collate.features  # FlattenChunks(AstraCollator(features=FeatureCaches))
    used = {k for part in (bundle.train, bundle.val) for i in range(len(part)) for s in part[i] for k in s["frame_keys"]}
    assert all(s["frames"] is None for s in bundle.train[0])  # no frame decoded
    assert sum(len(c) for c in sources.caches) == len(used)
    tower = VisionBackbone.from_pretrained(run.tower)
    readers = {name: open_dataset(run.run / "data" / name) for name in ("frontier", "lifelong")}
    keys = sorted(used)[::7]
    for episode, frame in keys:
        reader = readers["frontier" if "_frontier_" in episode else "lifelong"]
        with torch.no_grad():
            want = tower(load_frames(reader, episode, [frame], (64, 64)))
        got = sources.lookup([(episode, frame)])
        assert got.shape == want.shape == (1, 32, 4, 4) and float((got - want).abs().max()) < 1e-6
    batch = bundle.collate([bundle.train[0]])
    assert batch["frames"] is None and batch["backbone_features"].shape[1:] == (32, 4, 4)


def test_cached_and_in_the_loop_features_give_the_same_loss(run):
    recipe = recipe_on(run.tower)
    policy_config = dataclasses.replace(recipe.policy, backbone=str(run.tower.resolve()))
    cached = recipe.build_data(recipe.data, policy_config, run.run / "data", run.run / "data")
    plain = recipe.build_data(dataclasses.replace(recipe.data, cache_features=False), policy_config,
                              run.run / "data", run.run / "data")
    policy = recipe.build_policy(policy_config).eval()
    a, b = cached.collate([cached.train[0]]), plain.collate([plain.train[0]])
    assert b["frames"] is not None and "backbone_features" not in b
    with torch.no_grad():
        assert abs(float(policy.loss(a)) - float(policy.loss(b))) < 1e-5


def test_eval_from_the_checkpoint_works_and_refuses_another_tower(run, tmp_path, capsys):
    from navmem.cli.main import main
    from navmem.episode import save_episodes
    from navmem.tasks.objectnav import ObjectNavConfig, sample_objectnav

    episodes = tmp_path / "episodes.json.gz"
    save_episodes(episodes, sample_objectnav([4], 2, 0, ObjectNavConfig(size=64)).episodes)
    argv = ["eval", "--agent", "astra", "--checkpoint", str(run.run / "checkpoints" / "latest"), "--episodes",
            str(episodes), "--size", "64", "--height", "64", "--max-steps", "6", "--set", "planner=map"]
    assert main([*argv, "--out", str(tmp_path / "a")]) == 0
    assert json.loads(capsys.readouterr().out)["num_episodes"] == 2
    make_tower(run.tower, seed=5)  # other weights at the same path
    assert main([*argv, "--out", str(tmp_path / "b")]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error" in line]  # besides the progress line
    assert len(errors) == 1 and "trained on tower sha256" in errors[0] and str(run.tower) in errors[0]
    assert not (tmp_path / "b").exists()  # refused before the run directory is made
    make_tower(run.tower, seed=0)  # the tower again, for the other tests


@pytest.mark.parametrize("case", ["siglip", "patch-8", "not-a-model", "truncated"])
def test_a_tower_the_navigator_cannot_take_is_refused_in_one_line(case, tmp_path):
    from navmem.policies.astra.trainable import AstraTrainConfig, TrainableAstra

    path = tmp_path / "tower"
    if case == "siglip":
        make_tower(path, kind="siglip")
    elif case == "patch-8":
        make_tower(path, patch=8)
    elif case == "not-a-model":
        path.mkdir()
        (path / "notes.txt").write_text("no model here")
    else:
        make_tower(path)
        weights = path / "model.safetensors"
        weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    words = {"siglip": "a siglip_vision_model model, but the astra navigator", "patch-8": "8-pixel patches",
             "not-a-model": "no config.json, so not a model directory", "truncated": "cannot load backbone weights"}
    with pytest.raises(NavmemError, match=words[case]) as err:
        TrainableAstra(AstraTrainConfig(frame_height=64, frame_width=64, backbone=str(path)))
    assert "\n" not in str(err.value)


def test_a_missing_default_tower_stops_the_run_saying_how_to_make_it(tmp_path, monkeypatch):
    from navmem.train.recipes.astra_cpu import RECIPE, build_data

    monkeypatch.chdir(tmp_path)
    with pytest.raises(NavmemError, match=r"runs/vision-dinov3/backbone: no vision tower there .*navmem train "
                                          r"vision-cpu --out runs/vision-dinov3`.*--set policy.backbone=") as err:
        build_data(RECIPE.data, RECIPE.policy, None, tmp_path / "data")
    assert "\n" not in str(err.value) and not (tmp_path / "data").exists()  # nothing generated


def test_the_tiny_base_reads_the_old_hub_id_as_its_random_tower():
    """Runs and checkpoints from before towers by path recorded the stock hub id with the tiny base."""
    from navmem.policies.astra.configuration import DEFAULT_BACKBONE_ID
    from navmem.policies.astra.tiny import TINY_BACKBONE_SOURCE
    from navmem.policies.astra.trainable import AstraTrainConfig, TrainableAstra

    old = TrainableAstra(AstraTrainConfig(frame_height=64, frame_width=64, backbone=DEFAULT_BACKBONE_ID))
    new = TrainableAstra(AstraTrainConfig(frame_height=64, frame_width=64))
    assert old.navigator.config.base.backbone == TINY_BACKBONE_SOURCE
    a, b = old.state_dict(), new.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_a_run_from_before_towers_resumes_with_its_recorded_hub_id():
    """An old run recorded the stock hub id with the tiny base, and had no backbone_sha256 or cache_features:
    the same command with that --set hashes as it did then (the random tiny tower, features in the loop)."""
    from navmem.policies.astra.configuration import DEFAULT_BACKBONE_ID
    from navmem.train.config import config_hash, run_config
    from navmem.train.recipes.astra_cpu import LATER_DEFAULTS, RECIPE

    new = {"policy": {"backbone_sha256"}, "data": {"cache_features"}}
    s = RECIPE.sections()
    s["policy"] = dataclasses.replace(s["policy"], backbone=DEFAULT_BACKBONE_ID)
    config = run_config(s)
    old = {name: {k: v for k, v in section.items() if k not in new.get(name, set())} for name, section in config.items()}
    before = {name: {k: v for k, v in keys.items() if k not in new.get(name, set())} for name, keys in LATER_DEFAULTS.items()}
    assert config_hash(config, LATER_DEFAULTS) == config_hash(old, before)
    assert config_hash(run_config(RECIPE.sections()), LATER_DEFAULTS) != config_hash(old, before)  # the tower's default
