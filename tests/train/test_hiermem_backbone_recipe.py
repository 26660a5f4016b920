"""hiermem-cpu on a pretrained SigLIP tower: it trains on cached features, its checkpoints name the tower (path and
sha256), `navmem eval` runs them and refuses another tower, and a missing tower stops the run in one line."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest
import torch

from navmem.errors import NavmemError
from tower_helpers import write_tower

DATA = {"houses": "3:5", "episodes_per_house": 2, "noisy_rollouts": 1, "chunk": 8, "eval_per_house": 0}
POLICY = {"hidden_size": 64, "num_layers": 1, "window": 2, "long_term": 3}
TRAIN = {"steps": 3, "batch_size": 2, "warmup_steps": 1, "checkpoint_every": 3, "eval_every": 3, "eval_batches": 1}


def tower_recipe(tower: Path, **data):
    """hiermem-cpu at test sizes on the tower at `tower` (its frame size: the recipe's default follows it)."""
    from navmem.train.recipes.hiermem_cpu import RECIPE

    s = RECIPE.sections()
    s["data"] = dataclasses.replace(s["data"], **{**DATA, **data})
    s["policy"] = dataclasses.replace(s["policy"], backbone=str(tower), **POLICY)
    s["train"] = dataclasses.replace(s["train"], **TRAIN)
    return RECIPE.with_sections(s)


@pytest.fixture(scope="module")
def tower(tmp_path_factory) -> Path:
    """A random 32 px SigLIP tower, exported as vision-cpu exports one."""
    return write_tower(tmp_path_factory.mktemp("vision") / "backbone", seed=2)


@pytest.fixture(scope="module")
def run(tower, tmp_path_factory) -> Path:
    """A 3-step hiermem-cpu run on the tower, its features cached."""
    from navmem.train.loop import train

    out = tmp_path_factory.mktemp("hiermem-tower") / "run"
    torch.set_num_threads(1)
    result = train(tower_recipe(tower), out, progress=False)
    assert result.step == 3 and result.stopped == "finished"
    return out


def test_the_run_trains_on_the_frozen_tower_and_records_it(run, tower):
    import hashlib

    sha = hashlib.sha256((tower / "model.safetensors").read_bytes()).hexdigest()
    saved = json.loads((run / "checkpoints" / "latest" / "pretrained_model" / "config.json").read_text())["config"]
    recorded = json.loads((run / "run.json").read_text())["config"]["policy"]
    for config in (saved, recorded):
        assert (config["backbone"], config["backbone_sha256"]) == (str(tower.absolute()), sha)
        assert (config["image_size"], config["train_vision_tower"]) == (32, False)
    # only what trained is saved: the tower is read back from its directory
    from safetensors import safe_open

    with safe_open(run / "checkpoints" / "latest" / "pretrained_model" / "model.safetensors", "pt") as f:
        assert not [k for k in f.keys() if "vision_tower" in k] and f.keys()
    rows = [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "loss" in r] == [1, 2, 3]


def test_cached_features_equal_the_towers_own_and_batches_carry_them(run, tower):
    from navmem.data.pipelines.house_cache import CachedReader
    from navmem.policies.feature_cache import FeatureCache, FeatureSpec
    from navmem.policies.hiermem.trainable import HierMemTrainConfig, TrainableHierMem, resolve_config
    from navmem.train.recipes.hiermem_cpu import build_data

    (manifest,) = (run / "data" / "features").glob("*/manifest.json")
    spec = FeatureSpec(**{k: tuple(v) if isinstance(v, list) else v
                          for k, v in json.loads(manifest.read_text())["spec"].items()})
    cache = FeatureCache.open(run / "data" / "features", spec)
    config = resolve_config(HierMemTrainConfig(**json.loads((run / "run.json").read_text())["config"]["policy"]))
    policy = TrainableHierMem(config).policy.eval()
    reader = CachedReader(run / "data")
    episode = sorted(reader._frames)[0]
    frames = reader.frames(episode, [0, 1, 2])
    with torch.no_grad():
        own = policy.tower_features(policy.processor.preprocess(list(frames)))
    assert len(cache) > 3 and (own - cache.lookup([(episode, i) for i in range(3)])).abs().max() < 1e-6
    # the recipe's batches carry the cached features; with data.cache_features=false, pixels (same loss)
    recipe = tower_recipe(tower)
    cached = build_data(recipe.data, recipe.policy, run / "data", run / "unused")
    pixels = build_data(dataclasses.replace(recipe.data, cache_features=False), recipe.policy, run / "data",
                        run / "unused")
    a, b = cached.collate([cached.train[0]]), pixels.collate([pixels.train[0]])
    assert "vision_features" in a and "pixel_values" not in a and "pixel_values" in b
    with torch.no_grad():
        assert abs(float(policy.loss(a)) - float(policy.loss(b))) < 1e-5


def test_navmem_eval_runs_the_checkpoint_and_refuses_another_tower(run, tower, tmp_path, capsys):
    from navmem.cli.main import main

    episodes = tmp_path / "ep"
    assert main(["episodes", "--houses", "0:10", "--per-house", "1", "--split", "val_unseen", "--size", "64",
                 "--out", str(episodes)]) == 0
    args = ["eval", "--agent", "hiermem", "--checkpoint", str(run), "--episodes", str(episodes / "episodes.json.gz"),
            "--max-steps", "3", "--workers", "1"]
    assert main([*args, "--out", str(tmp_path / "ok")]) == 0
    rows = (tmp_path / "ok" / "results.jsonl").read_text().splitlines()
    assert len(rows) == 2
    capsys.readouterr()
    # the same path, other weights: refused by name, in one line, before any episode is run
    keep = tmp_path / "kept"
    shutil.copytree(tower, keep)
    try:
        write_tower(tower, seed=9)
        assert main([*args, "--out", str(tmp_path / "other")]) == 2
        errors = [ln for ln in capsys.readouterr().err.splitlines() if "error" in ln]
        assert len(errors) == 1 and "navmem eval: error: policy.backbone" in errors[0]
        assert "trained on tower sha256" in errors[0] and str(tower.absolute()) in errors[0]
        assert not (tmp_path / "other").exists()  # refused before the run directory is made
    finally:
        shutil.rmtree(tower)
        shutil.copytree(keep, tower)


def test_a_missing_tower_stops_the_run_at_once_saying_how_to_make_it(tmp_path, monkeypatch, capsys):
    from navmem.cli.main import main

    monkeypatch.chdir(tmp_path)
    assert main(["train", "hiermem-cpu", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "policy.backbone runs/vision-siglip/backbone: no such SigLIP tower" in err
    assert "navmem train vision-cpu --out runs/vision-siglip --set policy.kind=siglip" in err
    assert "--set policy.backbone=" in err
    assert not (tmp_path / "run").exists()


def test_a_frame_size_or_family_the_tower_cannot_take_is_refused_before_any_data(tower, tmp_path):
    from navmem.train.loop import train

    recipe = tower_recipe(tower)
    small = recipe.with_sections({**recipe.sections(),
                                  "policy": dataclasses.replace(recipe.policy, image_size=48)})
    with pytest.raises(NavmemError, match="policy.image_size 48 does not fit the SigLIP tower"):
        train(small, tmp_path / "a", progress=False)
    dino = tower_recipe(write_tower(tmp_path / "dino", kind="dinov3"))
    with pytest.raises(NavmemError, match="a dinov3_vit model, but the hiermem policy takes a SigLIP"):
        train(dino, tmp_path / "b", progress=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_runs_from_before_the_tower_hash_as_they_did():
    from navmem.train.config import config_hash, run_config
    from navmem.train.recipes.hiermem_cpu import RECIPE

    scratch = RECIPE.with_sections({**RECIPE.sections(),
                                    "policy": dataclasses.replace(RECIPE.policy, backbone="")})
    scratch = dataclasses.replace(scratch, policy=RECIPE.prepare_policy(scratch.policy))
    config = run_config(scratch.sections())
    # what such a run wrote before the tower settings existed: no backbone, a trained 48 px tower
    old = json.loads(json.dumps(config))
    for section, key in (("policy", "backbone"), ("policy", "backbone_sha256"), ("data", "cache_features")):
        del old[section][key]
    assert (old["policy"]["image_size"], old["policy"]["train_vision_tower"]) == (48, True)
    assert config_hash(config, RECIPE.later_defaults) == config_hash(old, RECIPE.later_defaults)


def test_a_chained_readers_frames_are_cached_beside_each_reader(run, tmp_path):
    """As a DAgger run reads its data and its rounds (RUN/dagger/round-k), chained: each reader's served frames
    are cached under its own root, and the batches read every frame from the cache that holds it."""
    from navmem.data.loaders.imitation import ChainedReader, ImitationDataset
    from navmem.data.pipelines.house_cache import CachedReader
    from navmem.policies.hiermem.trainable import HierMemTrainConfig, TrainableHierMem, resolve_config
    from navmem.train.recipes.hiermem_features import feature_collate

    info = json.loads((run / "data" / "meta" / "info.json").read_text())
    assert len(info["houses"]) == 2
    roots = [tmp_path / "data", tmp_path / "dagger" / "round-1"]
    for root, house in zip(roots, info["houses"]):  # one house each: disjoint episodes, as a round's rollouts are
        shutil.copytree(run / "data", root, ignore=shutil.ignore_patterns("features"))
        (root / "meta" / "info.json").write_text(json.dumps({**info, "houses": [house]}))
    readers = [CachedReader(root) for root in roots]
    data = ImitationDataset(ChainedReader(readers))
    config = resolve_config(HierMemTrainConfig(**json.loads((run / "run.json").read_text())["config"]["policy"]))
    collate = feature_collate(config, list(zip(roots, readers)), [data], progress=False)
    owned = [{str(r["episode_id"]) for r in reader.episodes} for reader in readers]
    for root, ids in zip(roots, owned):
        (manifest,) = (root / "features").glob("*/manifest.json")
        cached = {(e, f) for e, frames in json.loads(manifest.read_text())["episodes"] for f in frames}
        served = {(r["episode_id"], int(f)) for r in data.rows if r["episode_id"] in ids for f in r["memory"]}
        assert served and cached == served
    # a batch of both readers' samples (chained in order: the first row is the first reader's, the last the
    # second's): the loss of the tower run on their pixels
    assert data.rows[0]["episode_id"] in owned[0] and data.rows[-1]["episode_id"] in owned[1]
    policy = TrainableHierMem(config).policy.eval()
    items = [data[0], data[len(data.rows) - 1]]
    cached_batch, pixel_batch = collate(items), policy.processor.collate(items)
    assert "vision_features" in cached_batch and "pixel_values" not in cached_batch
    with torch.no_grad():
        assert abs(float(policy.loss(cached_batch)) - float(policy.loss(pixel_batch))) < 1e-5
