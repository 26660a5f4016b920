"""The astra recipe: astra-cpu generates its mixed data, trains a few steps, checkpoints, and the vlm agent
plays from the checkpoint with the map planner and the decision settings it was trained with."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from navmem.errors import NavmemError

# houses 3 (train) and 4 (val_unseen), 64 x 64 frames (16x: 1 token), short memories: seconds to generate
DATA = {"houses": "3:5", "frontier_episodes_per_house": 1, "lifelong_houses": "3:5", "lifelong_memory_lengths": "8",
        "memory": 6, "bank_every": 2, "max_frontiers": 3, "chunk": 3, "workers": 1, "eval_per_house": 0}
# on the random tiny tower (policy.backbone=): test_astra_tower_run trains on a pretrained one
POLICY = {"frame_height": 64, "frame_width": 64, "hidden_size": 64, "intermediate_size": 128, "num_hidden_layers": 2,
          "backbone": ""}
TRAIN = {"steps": 3, "batch_size": 1, "warmup_steps": 1, "checkpoint_every": 3, "eval_every": 3, "eval_batches": 1,
         "keep_checkpoints": 1}


def small_recipe(**data):
    """astra-cpu at test sizes."""
    from navmem.train.recipes.astra_cpu import RECIPE

    s = RECIPE.sections()
    s["data"] = dataclasses.replace(s["data"], **{**DATA, **data})
    s["policy"] = dataclasses.replace(s["policy"], **POLICY)
    s["train"] = dataclasses.replace(s["train"], **TRAIN)
    return RECIPE.with_sections(s)


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    from navmem.train.loop import train

    run = tmp_path_factory.mktemp("astra-run") / "run"
    torch.set_num_threads(1)
    result = train(small_recipe(), run, progress=False)
    assert result.step == 3 and result.stopped == "finished"
    return run


def test_recipe_states_its_frame_size_and_tokens_per_frame():
    from navmem.policies.astra.tiny import tiny_navigator
    from navmem.train.recipe import resolve_recipe
    from navmem.train.recipes.astra_cpu import _tokens_per_frame

    recipe = resolve_recipe("astra-cpu")
    assert recipe.policy.frame_size == (400, 352) and recipe.policy.rate == 16
    # the recipe's count is the navigator's own, and keeps >= 12 tokens a frame at 16x
    assert _tokens_per_frame(recipe.policy) == tiny_navigator(rate=16).tokens_per_frame(400, 352) == 12
    for rate, tokens in ((4, 42), (64, 4)):
        assert _tokens_per_frame(dataclasses.replace(recipe.policy, rate=rate)) == tokens


def test_data_mixes_both_pipelines_with_the_decision_settings(trained):
    from navmem.data.store.dataset import open_dataset

    for name in ("frontier", "lifelong"):
        ds = open_dataset(trained / "data" / name)
        assert ds.info["frames"]["sizes_hw"] == [[64, 64]]
    recipe = small_recipe()
    bundle = recipe.build_data(recipe.data, recipe.policy, trained / "data", trained / "data")
    chunk = bundle.train[0]
    episodes = {s["frame_keys"][0][0] for s in chunk}
    assert len(episodes) == 1 and 1 <= len(chunk) <= DATA["chunk"]  # one episode per chunk
    for s in chunk:
        assert len(s["poses"]) <= DATA["memory"] and len(s["frontiers"]) <= DATA["max_frontiers"]
    batch = bundle.collate([chunk])
    keys = {k for s in chunk for k in s["frame_keys"]}
    assert batch["frames"].shape[0] == len(keys)  # each shared frame once
    assert int(batch["frame_index"].shape[0]) == sum(len(s["frame_keys"]) for s in chunk)


def test_checkpoint_drives_the_vlm_agent_with_its_decision_settings(trained, tmp_path):
    from navmem.agents.base import AgentSpec
    from navmem.agents.factory import build_agent
    from navmem.eval.rollout import run_episode
    from navmem.sim.base import SimConfig
    from navmem.sim.embedded import EmbeddedSimulator
    from navmem.tasks.objectnav import ObjectNavConfig, sample_objectnav

    latest = trained / "checkpoints" / "latest"
    sim = EmbeddedSimulator(config=SimConfig(width=64, height=64))
    agent = build_agent(AgentSpec("vlm", str(latest), {"planner": "map"}), sim, 0)
    assert (agent.config.bank_every, agent.config.max_frontiers) == (2, 3)
    episode = sample_objectnav([4], 1, 0, ObjectNavConfig(size=64)).episodes[0]
    result = run_episode(sim, agent, episode, max_steps=12)
    stats = result.agent_stats
    assert stats["decisions"] >= 1 and stats["decisions"] == stats["parsed"] + stats["parse_failures"]
    # banking every 2nd step: the memory holds about half the steps (decisions add their current frame)
    assert agent.memory.num_frames <= result.steps // 2 + 1 + stats["decisions"]
    sim.close()


def test_shared_frames_give_the_same_loss_as_repeated_ones(trained):
    recipe = small_recipe()
    bundle = recipe.build_data(recipe.data, recipe.policy, trained / "data", trained / "data")
    chunk = bundle.train[0]
    shared = bundle.collate([chunk])
    plain = dict(shared)
    plain["frames"], plain["frame_index"] = shared["frames"][shared["frame_index"]], None
    policy = recipe.build_policy(recipe.policy).eval()
    with torch.no_grad():
        assert float(policy.loss(shared)) == pytest.approx(float(policy.loss(plain)), rel=1e-5)


def test_bad_frame_sizes_and_settings_are_refused():
    from navmem.policies.astra.trainable import AstraTrainConfig
    from navmem.train.recipes.astra_cpu import AstraDataConfig

    with pytest.raises(NavmemError, match="does not fit the backbone's 16-pixel patch"):
        AstraTrainConfig(frame_height=401)
    with pytest.raises(NavmemError, match="policy.base must be one of tiny, stock"):
        AstraTrainConfig(base="huge")
    with pytest.raises(NavmemError, match="lifelong_memory_lengths"):
        AstraDataConfig(lifelong_memory_lengths="fifty")
    for bad in (0.0, 1.0, float("nan")):
        with pytest.raises(NavmemError, match="data.min_target_fraction must lie in"):
            AstraDataConfig(min_target_fraction=bad)


def test_min_target_fraction_reaches_both_pipelines(trained):
    """The recipe's seen-target fraction is what both pipelines generate with (default: their own 0.004)."""
    from navmem.data.store.dataset import open_dataset
    from navmem.train.recipes.astra_cpu import AstraDataConfig, pipeline_configs

    for name in ("frontier", "lifelong"):
        assert open_dataset(trained / "data" / name).info["config"]["min_target_fraction"] == 0.004
    recipe = small_recipe()
    configs = pipeline_configs(AstraDataConfig(min_target_fraction=0.02), recipe.policy)
    assert [(name, config.min_target_fraction) for name, _, config in configs] == [("frontier", 0.02), ("lifelong", 0.02)]


def test_memory_cleared_per_subgoal_keeps_only_the_current_subgoals_frames(trained):
    from navmem.agents.base import AgentSpec, GoalSpec
    from navmem.agents.factory import build_agent
    from navmem.sim.base import Action, SimConfig
    from navmem.sim.embedded import EmbeddedSimulator
    from navmem.tasks.lifelong import LifelongTaskConfig, sample_lifelong

    latest = str(trained / "checkpoints" / "latest")
    sim = EmbeddedSimulator(config=SimConfig(width=64, height=64))
    episode = sample_lifelong([4], 1, 0, LifelongTaskConfig(size=64, min_subtasks=2, max_subtasks=2,
                                                            goal_kinds=("category",))).episodes[0]
    held = {}
    for clear in (False, True):
        agent = build_agent(AgentSpec("vlm", latest, {"planner": "map", "bank_every": "1",
                                                      "clear_memory_per_subgoal": str(clear).lower()}), sim, 0)
        obs = sim.reset(episode)
        agent.reset(GoalSpec.from_episode(episode))
        for subgoal in (0, 1):  # five steps on each sub-goal, turning in place
            for _ in range(5):
                obs.subgoal = subgoal
                agent.act(obs)
                obs = sim.step(Action.TURN_LEFT)
        held[clear] = agent.memory.num_frames
    assert held[False] == 10 and held[True] == 5  # one frame a step; cleared: only the second sub-goal's
    sim.close()


def test_astra_3b_is_the_seeds_setting_and_estimates_its_hardware():
    from navmem.train.recipe import resolve_recipe
    from navmem.train.recipes.astra_3b import describe, resources

    recipe = resolve_recipe("astra-3b")
    assert (recipe.policy.base, recipe.policy.rate, recipe.policy.frame_size) == ("stock", 16, (720, 640))
    assert recipe.policy.backbone == "facebook/dinov3-vitb16-pretrain-lvd1689m" and not recipe.policy.train_vision
    t = recipe.train
    assert (t.lr, t.warmup_ratio, t.epochs, t.precision, t.gradient_checkpointing) == (1e-5, 0.05, 2.0, "auto", True)
    r = resources(recipe)
    parts = r["parameters_by_part"]
    # trained: the compressor and the language model (embeddings tied to the head); frozen: DINOv3, Qwen's tower
    assert r["trained_parameters"] == parts["compressor"] + parts["language_model"] + parts["lm_head"]
    assert r["frozen_parameters"] == parts["backbone"] + parts["qwen_vision"]
    assert 3.8e9 < r["parameters"] < 4.0e9 and 80e6 < parts["backbone"] < 90e6
    assert r["tokens_per_frame"] == 30  # AstraNav-Memory's ~30 tokens a 720 x 640 frame at 16x
    assert "GPUs" in describe(recipe)


def test_kill_9_then_the_same_command_resumes_bit_equal(trained, tmp_path):
    """As the learning issue asks of every policy: kill -9 twice mid-run, the same command finishes it."""
    import signal
    import subprocess
    import sys
    import time

    from safetensors.torch import load_file
    from train_helpers import subprocess_env

    from navmem.train.loop import train
    from navmem.train.report import read_metrics

    data = trained / "data"
    steps = {**TRAIN, "steps": 10, "checkpoint_every": 2, "eval_every": 0, "keep_checkpoints": 2}
    sets = [f"data.{k}={v}" for k, v in DATA.items()] + [f"policy.{k}={v}" for k, v in POLICY.items()]
    sets += [f"train.{k}={v}" for k, v in steps.items()]
    reference = tmp_path / "reference"
    recipe = small_recipe()
    s = recipe.sections()
    s["train"] = dataclasses.replace(s["train"], **steps)
    train(recipe.with_sections(s), reference, data_dir=data, progress=False)

    def last(run):
        rows = [r for r in read_metrics(run / "metrics.jsonl") if "loss" in r] if (run / "metrics.jsonl").exists() else []
        return rows[-1]["step"] if rows else 0

    command = [sys.executable, "-m", "navmem.cli.main", "train", "astra-cpu", "--out", str(tmp_path / "run"),
               "--data", str(data), "--quiet", *[a for x in sets for a in ("--set", x)]]
    run, kills = tmp_path / "run", []
    for target in (3, 6):
        proc = subprocess.Popen(command, env=subprocess_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 240
        while last(run) < target and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        assert proc.poll() is None, f"the run ended before its kill: {proc.stderr.read().decode()[-500:]}"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        kills.append(last(run))
    finish = subprocess.run(command, env=subprocess_env(), capture_output=True, text=True, timeout=300)
    assert finish.returncode == 0, finish.stderr[-2000:]
    assert "resumed from step" in finish.stdout and "finished at step 10" in finish.stdout and kills[0] < kills[1] < 10
    a = load_file(str(reference / "checkpoints" / "latest" / "pretrained_model" / "model.safetensors"))
    b = load_file(str(run / "checkpoints" / "latest" / "pretrained_model" / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_kind_weight_weighs_the_kind_word_and_is_the_plain_loss_at_one(trained):
    """At 1 the loss is the model's own mean cross-entropy; above it the kind word counts that many times."""
    import torch.nn.functional as F

    from navmem.policies.astra.trainable import AstraTrainConfig, TrainableAstra
    from navmem.train.recipes.astra_cpu import build_data

    recipe = small_recipe()
    bundle = build_data(recipe.data, recipe.policy, trained / "data", trained / "unused")
    batch = bundle.collate([bundle.train[0]])
    plain = TrainableAstra(dataclasses.replace(recipe.policy, kind_weight=1.0)).eval()
    heavy = TrainableAstra(dataclasses.replace(recipe.policy, kind_weight=5.0)).eval()
    heavy.load_state_dict(plain.state_dict())
    with torch.no_grad():
        out = plain.forward_batch(batch)
        labels = batch["labels"][:, 1:]
        ce = F.cross_entropy(out.logits[:, :-1].float().transpose(1, 2), labels, ignore_index=-100, reduction="none")
        mask = labels != -100
        kind = mask & torch.isin(labels, heavy.kind_token_ids())
        assert int(kind.sum()) == labels.shape[0]  # one kind word per answer
        want = (ce[mask].sum() + 4.0 * ce[kind].sum()) / (mask.sum() + 4.0 * kind.sum())
        assert float(plain.loss(batch)) == pytest.approx(float(ce[mask].mean()), rel=1e-5)
        assert float(heavy.loss(batch)) == pytest.approx(float(want), rel=1e-5)
    texts = [heavy.tokenizer.decode([t]) for t in heavy.kind_token_ids().tolist()]
    assert any("next" in t for t in texts) and any("target" in t for t in texts)
    with pytest.raises(NavmemError, match="kind_weight"):
        AstraTrainConfig(kind_weight=0.0)


def test_runs_from_before_the_later_settings_keep_their_hash():
    """A run config written before data.current_views / min_target_fraction and policy.kind_weight /
    train_backbone existed hashes as today's defaults do, so such a run resumes; a changed value does not."""
    from navmem.train.config import config_hash, run_config
    from navmem.train.recipe import resolve_recipe

    recipe = resolve_recipe("astra-cpu")
    config = run_config(recipe.sections())
    old = {name: {k: v for k, v in section.items() if k not in recipe.later_defaults.get(name, {})}
           if isinstance(section, dict) else section for name, section in config.items()}
    assert old != config and config_hash(old, recipe.later_defaults) == config_hash(config, recipe.later_defaults)
    changed = {**config, "data": {**config["data"], "min_target_fraction": 0.02}}
    assert config_hash(changed, recipe.later_defaults) != config_hash(config, recipe.later_defaults)


def test_navmem_calibrate_target_reads_the_answers_and_picks_the_best_f05(trained, tmp_path, capsys):
    import json

    from navmem.cli.main import main

    out = tmp_path / "target.json"
    assert main(["calibrate", "target", str(trained / "checkpoints" / "latest"), str(trained / "data"),
                 "--chunks", "5", "--json", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    result = json.loads(lines[-1])
    assert json.loads(out.read_text())["target_threshold"] == result["target_threshold"]
    kinds = result["kinds"]
    read = sum(k["answers"] for k in kinds.values())
    assert read >= 5  # the decisions of 5 chunks
    assert result["answers"] <= read and result["targets"] == kinds.get("target", {}).get("answers", 0)
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines if line.startswith("| 0.")]
    f05 = [float(r[4]) for r in rows]
    assert result["f05"] == pytest.approx(max(f05), abs=5e-4)
    assert lines[-2] == f"best F0.5 {max(f05):.3f} at target_threshold={result['target_threshold']:.2f}"
