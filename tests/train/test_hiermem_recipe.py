"""The hiermem recipes: hiermem-cpu builds, trains a few steps on tiny data, checkpoints, and the agent acts from it."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from navmem.errors import NavmemError

# Houses 3 (train) and 4 (val_unseen), two episodes each, 32 px: generation takes a few seconds.
DATA = {"houses": "3:5", "episodes_per_house": 2, "noisy_rollouts": 1, "chunk": 8, "eval_per_house": 0}
POLICY = {"image_size": 32, "vision_hidden": 32, "hidden_size": 64, "num_layers": 1, "window": 2, "long_term": 3}
TRAIN = {"steps": 4, "batch_size": 2, "warmup_steps": 1, "checkpoint_every": 2, "eval_every": 2,
         "eval_batches": 1, "keep_checkpoints": 2}


def small_recipe(**data):
    """hiermem-cpu at test sizes."""
    from navmem.train.recipes.hiermem_cpu import RECIPE

    s = RECIPE.sections()
    s["data"] = dataclasses.replace(s["data"], **{**DATA, **data})
    s["policy"] = dataclasses.replace(s["policy"], **POLICY)
    s["train"] = dataclasses.replace(s["train"], **TRAIN)
    return RECIPE.with_sections(s)


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A 4-step hiermem-cpu run on the tiny data."""
    from navmem.train.loop import train

    run = tmp_path_factory.mktemp("hiermem-run") / "run"
    torch.set_num_threads(1)
    result = train(small_recipe(), run, progress=False)
    assert result.step == 4 and result.stopped == "finished"
    return run


def test_recipes_resolve_and_list():
    from navmem.train.recipe import recipe_lines, resolve_recipe

    recipe = resolve_recipe("hiermem-cpu")
    assert recipe.policy_name == "hiermem"
    assert recipe.policy.train_vision_tower  # random tower: it must train
    lines = "\n".join(recipe_lines())
    for name in ("hiermem-cpu", "hiermem-7b", "hiermem-0.5b"):
        assert name in lines and f"{name}  " in lines
        assert "not built yet" not in [ln for ln in recipe_lines() if ln.startswith(name + " ")][0]


def test_gpu_recipes_use_the_seed_setting_and_estimate_resources():
    from navmem.train.recipe import resolve_recipe
    from navmem.train.recipes.hiermem_gpu import resources

    gpus = {}
    for name in ("hiermem-7b", "hiermem-0.5b"):
        r = resolve_recipe(name)
        assert (r.policy.window, r.policy.long_term, r.policy.long_term_unit) == (8, 1568, "slots")
        assert not r.policy.train_vision_tower and r.train.lr == pytest.approx(3e-5)
        est = resources(r)
        # everything but the frozen SigLIP trains; 16 bytes a trained parameter (bf16 weight and grad,
        # fp32 master, two Adam moments) and 2 a frozen one
        assert est["trained_parameters"] + est["frozen_parameters"] == est["parameters"]
        assert est["frozen_parameters"] == est["parameters_by_part"]["vision_tower"]
        assert est["training_state_gib"] * 2**30 == pytest.approx(
            16 * est["trained_parameters"] + 2 * est["frozen_parameters"], rel=1e-9)
        gpus[name] = est["gpus"]
    assert gpus["hiermem-0.5b"] == 1 and gpus["hiermem-7b"] >= 2


def test_chunks_hold_consecutive_steps_of_one_rollout(tmp_path):
    from navmem.data.imitation_loader import ImitationDataset
    from navmem.train.recipes.hiermem_data import CachedReader, EpisodeChunks, HierMemDataConfig, generate_cache

    root = generate_cache(HierMemDataConfig(**{**DATA, "houses": "3:4"}), 32, tmp_path / "data")
    reader = CachedReader(root)
    ids = {r["episode_id"] for r in reader.episodes}
    assert any("_n1" in i for i in ids) and any("_n1" not in i for i in ids)  # follower and noisy rollouts
    samples = ImitationDataset(reader, splits=["train"])
    chunks = EpisodeChunks(samples, 8)
    assert chunks.num_samples() == len(samples)
    seen = set()
    for chunk in chunks.items:
        assert 1 <= len(chunk) <= 8
        rows = [samples.rows[i] for i in chunk]
        assert len({r["episode_id"] for r in rows}) == 1
        assert len({r["sample_id"].rsplit("_", 2)[1] for r in rows}) == 1
        steps = [r["memory"][-1] for r in rows]
        assert steps == list(range(steps[0], steps[0] + len(steps)))
        seen.update(chunk)
    assert seen == set(range(len(samples)))
    frames = reader.frames(rows[0]["episode_id"], [0])
    assert frames.shape == (1, 32, 32, 3) and frames.dtype == np.uint8
    # the cache is reused for the same config and refused for another
    assert generate_cache(HierMemDataConfig(**{**DATA, "houses": "3:4"}), 32, root) == root
    with pytest.raises(NavmemError, match="another data config"):
        generate_cache(HierMemDataConfig(**{**DATA, "houses": "3:4", "noise": 0.5}), 32, root)


def test_training_checkpoints_and_the_agent_acts_from_latest(trained):
    from navmem.agents.base import GoalSpec
    from navmem.agents.hiermem import HierMemAgent, build_hiermem_agent
    from navmem.policies.hiermem.trainable import HierMemTrainConfig, TrainableHierMem
    from navmem.sim.base import Action, SimConfig
    from navmem.sim.embedded import EmbeddedSimulator
    from navmem.train.recipes.hiermem_data import CachedReader

    latest = trained / "checkpoints" / "latest"
    assert (latest / "trainable.safetensors").is_file()
    assert json.loads((latest / "policy.json").read_text())["policy"] == "hiermem"
    rows = [json.loads(ln) for ln in (trained / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "loss" in r] == [1, 2, 3, 4]
    assert any("val_loss" in r for r in rows)

    agent = build_hiermem_agent(None, 0, str(latest), {})
    assert isinstance(agent, HierMemAgent)
    # the loaded weights are the trained ones: equal to the safetensors file, and not the fresh init
    from safetensors.torch import load_file

    saved = load_file(str(latest / "trainable.safetensors"))
    own = dict(agent.policy.named_parameters())
    for name, tensor in saved.items():
        assert torch.equal(own[name.removeprefix("policy.")], tensor)
    fresh = TrainableHierMem(HierMemTrainConfig(**POLICY))
    assert any(not torch.equal(p, saved[f"policy.{n}"]) for n, p in fresh.policy.named_parameters())

    # it acts in the simulator on an episode of a cached house
    reader = CachedReader(trained / "data")
    from navmem.data.imitation import bc_episodes

    episode = bc_episodes(reader)[0].episode
    sim = EmbeddedSimulator(SimConfig(width=64, height=64))
    try:
        sim.load_scene(episode.scene_id)
        obs = sim.reset(episode)
        agent.reset(GoalSpec.from_episode(episode))
        for _ in range(3):
            action = agent.act(obs)
            assert isinstance(action, Action)
            if action == Action.STOP:
                break
            obs = sim.step(action)
    finally:
        sim.close()
    assert agent.stats["steps"] >= 1


def test_a_corrupt_train_checkpoint_is_refused(trained, tmp_path):
    import shutil

    from navmem.agents.hiermem import build_hiermem_agent

    copy = tmp_path / "ckpt"
    shutil.copytree((trained / "checkpoints" / "latest").resolve(), copy)
    weights = copy / "trainable.safetensors"
    weights.write_bytes(weights.read_bytes()[:-100])
    with pytest.raises(NavmemError, match="truncated|corrupt"):
        build_hiermem_agent(None, 0, str(copy), {})


def test_bad_settings_are_refused():
    from navmem.train.recipes.hiermem_data import HierMemDataConfig

    with pytest.raises(NavmemError, match="data.noise"):
        HierMemDataConfig(noise=1.5)
    with pytest.raises(NavmemError, match="selects no house"):
        HierMemDataConfig(houses="5:5")


def test_pushed_rollouts_reach_states_the_follower_avoids_and_the_follower_labels_them(tmp_path):
    from navmem.data.imitation_loader import ImitationDataset
    from navmem.data.semantic_labels import semantic_classes
    from navmem.train.recipes.hiermem_cpu import _drop_noisy
    from navmem.train.recipes.hiermem_data import CachedReader, HierMemDataConfig, _forward_pusher, generate_cache

    act = _forward_pusher("e", 0)
    moves = [act(None) for _ in range(400)]
    again = _forward_pusher("e", 0)
    assert [again(None) for _ in range(400)] == moves  # seeded by the episode id
    assert 0.78 < moves.count(1) / 400 < 0.92 and set(moves) <= {1, 2, 3}
    config = HierMemDataConfig(**{**DATA, "houses": "3:4", "noisy_rollouts": 0, "push_rollouts": 1})
    reader = CachedReader(generate_cache(config, 32, tmp_path / "data"))
    ids = {r["episode_id"] for r in reader.episodes}
    pushed = {i for i in ids if i.endswith("_p1")}
    # pushed rollouts (one per episode and instruction source) of every follower rollout
    assert pushed and {i.rsplit("_", 2)[0] for i in pushed} == ids - pushed
    info = {r["episode_id"]: json.loads(r["info_json"]) for r in reader.episodes}
    # the pusher drives about half the steps (beta = 1 - push_noise), the follower labels every one
    driven = [1 - info[e]["expert_steps"] / r["num_steps"] for e in pushed for r in reader.episodes
              if r["episode_id"] == e]
    assert 0.3 < float(np.mean(driven)) < 0.7
    assert all(info[e]["beta"] == 0.5 for e in pushed)
    samples = ImitationDataset(reader, splits=["train"])
    assert {r["episode_id"] for r in samples.rows} & pushed
    assert all(r["category_grid"] and len(bytes.fromhex(r["category_grid"])) == 144 for r in samples.rows)
    assert max(max(bytes.fromhex(r["category_grid"])) for r in samples.rows) < len(semantic_classes())
    _drop_noisy(samples)  # data.serve_noisy=false keeps the follower's own rollouts only
    assert not {r["episode_id"] for r in samples.rows} & pushed
