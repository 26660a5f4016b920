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
POLICY = {"backbone": "", "image_size": 32, "vision_hidden": 32, "hidden_size": 64, "num_layers": 1, "window": 2, "long_term": 3}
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
    # the pretrained SigLIP tower, frozen as Move-to-Anything's; from scratch, the random tower trains
    assert recipe.policy.backbone == "runs/vision-siglip/backbone" and not recipe.policy.tower_trains
    assert dataclasses.replace(recipe.policy, backbone="").tower_trains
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
    from navmem.data.loaders.imitation import ImitationDataset
    from navmem.data.pipelines.house_cache import CachedReader, generate_cache
    from navmem.train.recipes.hiermem_data import HierMemDataConfig, episode_chunks

    root = generate_cache(HierMemDataConfig(**{**DATA, "houses": "3:4"}), 32, tmp_path / "data")
    reader = CachedReader(root)
    ids = {r["episode_id"] for r in reader.episodes}
    assert any("_n1" in i for i in ids) and any("_n1" not in i for i in ids)  # follower and noisy rollouts
    samples = ImitationDataset(reader, splits=["train"])
    chunks = episode_chunks(samples, 8)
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
    from navmem.data.pipelines.house_cache import CachedReader

    latest = trained / "checkpoints" / "latest"
    assert (latest / "pretrained_model" / "model.safetensors").is_file()
    assert json.loads((latest / "pretrained_model" / "config.json").read_text())["policy"] == "hiermem"
    rows = [json.loads(ln) for ln in (trained / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "loss" in r] == [1, 2, 3, 4]
    assert any("val_loss" in r for r in rows)

    agent = build_hiermem_agent(None, 0, str(latest), {})
    assert isinstance(agent, HierMemAgent)
    # the run itself and its step directory name the same checkpoint
    for form in (trained, latest.resolve()):
        other = build_hiermem_agent(None, 0, str(form), {})
        assert all(torch.equal(p, q) for p, q in zip(other.policy.parameters(), agent.policy.parameters()))
    # the loaded weights are the trained ones: equal to the safetensors file, and not the fresh init
    from safetensors.torch import load_file

    saved = load_file(str(latest / "pretrained_model" / "model.safetensors"))
    own = dict(agent.policy.named_parameters())
    for name, tensor in saved.items():
        assert torch.equal(own[name.removeprefix("policy.")], tensor)
    fresh = TrainableHierMem(HierMemTrainConfig(**POLICY))
    assert any(not torch.equal(p, saved[f"policy.{n}"]) for n, p in fresh.policy.named_parameters())

    # it acts in the simulator on an episode of a cached house
    reader = CachedReader(trained / "data")
    from navmem.data.pipelines.bc import bc_episodes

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
    weights = copy / "pretrained_model" / "model.safetensors"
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
    from navmem.data.loaders.imitation import ImitationDataset
    from navmem.sim.semantic_labels import semantic_classes
    from navmem.train.recipes.hiermem_bundle import _drop_noisy
    from navmem.data.pipelines.house_cache import CachedReader, generate_cache
    from navmem.data.pipelines.perturbed import forward_pusher
    from navmem.train.recipes.hiermem_data import HierMemDataConfig

    act = forward_pusher("e", 0)
    moves = [act(None) for _ in range(400)]
    again = forward_pusher("e", 0)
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


def test_dagger_rolls_out_the_checkpoint_and_the_follower_labels_every_state(trained, tmp_path):
    from navmem.data.pipelines.imitation import make_expert
    from navmem.episode import Episode
    from navmem.sim.base import SimConfig
    from navmem.sim.embedded import EmbeddedSimulator
    from navmem.data.pipelines.dagger import generate_dagger_cache, repeat_for_share
    from navmem.data.pipelines.house_cache import CachedReader
    from navmem.train.recipes.hiermem_data import HierMemDataConfig

    checkpoint = str(trained / "checkpoints" / "latest")
    config = HierMemDataConfig(**{**DATA, "houses": "3:4", "dagger_checkpoint": checkpoint, "dagger_houses": "3:5",
                                  "dagger_episodes": 2, "dagger_beta": 0.0, "dagger_step_cap": 12, "workers": 1})
    root = generate_dagger_cache(config, 32, tmp_path / "dagger")
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["houses"] == [3]  # house 4 is val_unseen: never rolled out for training
    assert info["generation"]["checkpoint"] == str(Path(checkpoint).resolve())
    reader = CachedReader(root)
    assert reader.episodes and all(r["episode_id"].endswith("_d1") for r in reader.episodes)
    # beta = 0: the policy drove every step; replaying its actions, each label is the follower's
    # action at the state reached (a fresh follower sees the same calls as generation did)
    sim = EmbeddedSimulator(SimConfig(width=32, height=32))
    checked = 0
    for row in reader.episodes:
        meta = json.loads(row["info_json"])
        assert meta["beta"] == 0.0 and row["num_steps"] <= 12
        episode = Episode.from_dict(meta["episode"])
        goal = episode.goals[0]
        expert = make_expert(sim)
        obs = sim.reset(episode)
        samples = sorted((s for s in reader.samples if s["episode_id"] == row["episode_id"]),
                         key=lambda s: json.loads(s["extra_json"])["step"])
        for s in samples:
            extra = json.loads(s["extra_json"])
            assert s["target_action"] == int(expert.next_action(obs.state, goal.position, goal.radius))
            assert extra["beta"] == 0.0
            checked += 1
            if extra["executed_action"] != 0:
                obs = sim.step(extra["executed_action"])
    sim.close()
    assert checked == len(reader.samples)
    assert generate_dagger_cache(config, 32, tmp_path / "dagger") == root  # finished: reused as is
    other = dataclasses.replace(config, dagger_beta=0.5)
    with pytest.raises(NavmemError, match="another checkpoint or config"):
        generate_dagger_cache(other, 32, tmp_path / "dagger")
    items = [[0], [1], [2], [3], [4], [5]]
    mixed = repeat_for_share(items, [False, False, False, False, True, True], 0.5)
    assert mixed.count([4]) == 2 and len(mixed) == 8


def test_init_from_starts_a_fresh_run_from_the_checkpoints_weights(trained, tmp_path):
    from safetensors.torch import load_file

    from navmem.train.loop import train

    s = small_recipe().sections()
    s["train"] = dataclasses.replace(s["train"], steps=1, checkpoint_every=1, lr=1e-9, warmup_steps=0,
                                     init_from=str(trained))
    result = train(small_recipe().with_sections(s), tmp_path / "ft", data_dir=trained / "data", progress=False)
    assert result.step == 1
    start = load_file(str(next((trained / "checkpoints" / "latest").glob("pretrained_model/*.safetensors"))))
    after = load_file(str(next((tmp_path / "ft" / "checkpoints" / "latest").glob("pretrained_model/*.safetensors"))))
    # one step at lr 1e-9 from the checkpoint's weights: equal to them within the step's size
    assert start.keys() == after.keys()
    assert max(float((start[k].float() - after[k].float()).abs().max()) for k in start) < 1e-6
    bad = dict(s)
    bad["train"] = dataclasses.replace(s["train"], init_from=str(tmp_path / "nowhere"))
    with pytest.raises(NavmemError, match="init_from"):
        train(small_recipe().with_sections(bad), tmp_path / "ft2", data_dir=trained / "data", progress=False)


def _run_copy(trained: Path, where: Path) -> Path:
    """A copy of the trained run (its latest link kept), so that what a test writes into it stays there."""
    import shutil

    shutil.copytree(trained, where, symlinks=True)
    return where


def test_navmem_calibrate_stop_prints_the_table_and_writes_the_best_f1(trained, tmp_path, capsys):
    from navmem.cli.main import main
    from navmem.policies.hiermem.calibration import THRESHOLDS

    run = _run_copy(trained, tmp_path / "run")
    checkpoint = run / "checkpoints" / "latest"
    assert main(["calibrate", "stop", str(checkpoint), str(run / "data"), "--exclude-houses", "0:1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    result = json.loads(lines[-1])
    written = json.loads((run / "calibration_stop.json").read_text())
    assert written == {**result, "calibrate": "stop", "checkpoint": str(checkpoint.resolve()), "sample": False}
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines[3:-1]]
    assert [float(r[0]) for r in rows] == list(THRESHOLDS)
    f1 = [float(r[4]) for r in rows]
    assert result["f1"] == pytest.approx(max(f1), abs=5e-4)
    assert float(rows[f1.index(max(f1))][0]) == result["stop_threshold"]  # the lowest T of the best F1
    assert lines[0].startswith(f"{result['samples']} held-out samples ({result['stops']} STOP)")
    # every val_unseen house excluded: nothing left to calibrate on, one line
    assert main(["calibrate", "stop", str(checkpoint), str(run / "data"), "--exclude-houses", "0:5"]) == 2
    assert "no held-out chunk outside houses 0:5" in capsys.readouterr().err


def test_the_recipe_calibrates_its_last_step_into_the_run(trained, tmp_path):
    from navmem.agents.hiermem import run_decision
    from navmem.train.recipe import DataBundle, EvalContext
    from navmem.train.recipes.hiermem_cpu import calibrate_run
    from navmem.train.recipes.hiermem_data import HierMemDataConfig

    run = _run_copy(trained, tmp_path / "run")
    latest = run / "checkpoints" / "latest"
    ctx = EvalContext(run_dir=run, data=DataBundle(train=[], collate=list, sources=(str(run / "data"),)),
                      device="cpu", config={})
    result = calibrate_run(latest, ctx, HierMemDataConfig(**{**DATA, "eval_houses": "0:1"}))
    written = json.loads((run / "calibration_stop.json").read_text())
    assert written == {**result, "calibrate": "stop", "checkpoint": str(latest.resolve()), "sample": True}
    options = {"stop_threshold": repr(float(result["stop_threshold"])), "sample": "true"}
    assert run_decision(run) == (options, run / "calibration_stop.json")
    assert run_decision(latest) == run_decision(latest.resolve())


def test_a_plain_eval_of_the_calibrated_step_uses_the_runs_stop_threshold(trained, tmp_path, capsys):
    import shutil

    from navmem.cli.main import main

    run = _run_copy(trained, tmp_path / "run")
    step = (run / "checkpoints" / "latest").resolve()
    # a threshold low enough that some first step stops on it, so that using it shows in the actions
    (run / "calibration_stop.json").write_text(json.dumps({"calibrate": "stop", "checkpoint": str(step),
                                                           "stop_threshold": 0.05}))
    episodes = tmp_path / "ep"
    assert main(["episodes", "--houses", "0:10", "--per-house", "1", "--split", "val_unseen", "--size", "64",
                 "--out", str(episodes)]) == 0

    def evaluate(name: str, checkpoint: Path, *sets: str) -> tuple[dict, list]:
        out = tmp_path / name
        extra = [a for s in sets for a in ("--set", s)]
        assert main(["eval", "--agent", "hiermem", "--checkpoint", str(checkpoint), "--episodes",
                     str(episodes / "episodes.json.gz"), "--out", str(out), "--max-steps", "3", "--workers", "1",
                     *extra]) == 0
        rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
        return json.loads((out / "metrics.json").read_text())["agent"]["options"], [r["steps"] for r in rows]

    plain = evaluate("plain", run)
    assert f"stop_threshold=0.05 from {run / 'calibration_stop.json'}" in capsys.readouterr().err
    assert plain == evaluate("explicit", run, "stop_threshold=0.05")  # recorded and acted as if given
    assert plain[0] == {"stop_threshold": "0.05"}
    # a run that draws its moves: both options come from the file, each one the command sets wins
    (run / "calibration_stop.json").write_text(json.dumps({"checkpoint": str(step), "stop_threshold": 0.05,
                                                           "sample": True}))
    assert evaluate("drawn", run)[0] == {"stop_threshold": "0.05", "sample": "true"}
    assert evaluate("argmax-moves", run, "sample=false")[0] == {"stop_threshold": "0.05", "sample": "false"}
    wins = evaluate("wins", step, "stop_threshold=0.9", "sample=false")  # explicit values still win
    assert wins[0] == {"stop_threshold": "0.9", "sample": "false"} and wins[1] != plain[1]
    argmax = evaluate("argmax", _run_copy(trained, tmp_path / "uncalibrated"))
    assert argmax[0] == {} and argmax[1] != plain[1]
    # a saved policy outside its run, or a calibration of another step, gives the plain argmax
    bare = tmp_path / "saved"
    shutil.copytree(step / "pretrained_model", bare)
    assert evaluate("bare", bare) == argmax
    (run / "calibration_stop.json").write_text(json.dumps({"checkpoint": str(run / "checkpoints" / "00000002"),
                                                           "stop_threshold": 0.05}))
    assert evaluate("stale", run)[0] == {}
    (run / "calibration_stop.json").write_text(json.dumps({"checkpoint": str(step), "stop_threshold": "low"}))
    assert main(["eval", "--agent", "hiermem", "--checkpoint", str(run), "--episodes",
                 str(episodes / "episodes.json.gz"), "--out", str(tmp_path / "bad")]) == 2
    assert "calibration_stop.json: stop_threshold must be a number in (0, 1], got 'low'" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_navmem_eval_takes_the_run_its_step_checkpoint_or_the_saved_policy(trained, tmp_path, capsys):
    import shutil

    from navmem.cli.main import main

    episodes = tmp_path / "ep"
    assert main(["episodes", "--houses", "0:10", "--per-house", "1", "--split", "val_unseen", "--size", "64",
                 "--out", str(episodes)]) == 0
    step = (trained / "checkpoints" / "latest").resolve()
    bare = tmp_path / "saved"
    shutil.copytree(step / "pretrained_model", bare)
    results = {}
    for name, form in (("run", trained), ("step", step), ("bare", bare)):
        out = tmp_path / name
        assert main(["eval", "--agent", "hiermem", "--checkpoint", str(form), "--episodes",
                     str(episodes / "episodes.json.gz"), "--out", str(out), "--max-steps", "3", "--workers", "1"]) == 0
        rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
        results[name] = [(r["episode_id"], r["steps"], r.get("actions")) for r in rows]
    capsys.readouterr()
    assert results["run"] == results["step"] == results["bare"] and results["run"]
    # a run is recorded by the hash of the checkpoint its latest names, as that step directory is
    hashes = {n: json.loads((tmp_path / n / "metrics.json").read_text())["agent"]["checkpoint_sha256"] for n in results}
    assert hashes["run"] == hashes["step"] != hashes["bare"]
