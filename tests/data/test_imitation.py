"""Behaviour cloning and DAgger data: labels replayed against a fresh follower, expert success, beta's two ends,
inflection weights, determinism, composed episodes refused, and the episode-grouped loader."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from data_helpers import module_sim

from navmem.agents.baselines import RandomAgent
from navmem.data.loaders.imitation import (
    ChainedReader,
    EpisodeBatchSampler,
    ImitationDataset,
    ShardReader,
    collate_imitation,
)
from navmem.data.pipelines.bc import PIPELINE, BcConfig, BcEpisode, bc_episodes, dagger_shard, generate_shard
from navmem.data.pipelines.imitation import (
    agent_policy,
    check_trainable,
    dagger_beta,
    dagger_rollout,
    expert_rollout,
    inflection_coefficient,
    inflection_flags,
    inflection_weights,
)
from navmem.data.store.shard import EPISODE_COLUMNS, SAMPLE_COLUMNS, STEP_COLUMNS
from navmem.data.store.write import write_shard
from navmem.episode import Goal
from navmem.errors import NavmemError
from navmem.policies.action_loss import weighted_action_loss
from navmem.sim.base import Action, AgentState
from navmem.sim.follower import ShortestPathFollower
from navmem.sim.motion import MotionModel

SIZE = 64
SCENE = "house_00003"
CONFIG = BcConfig(seed=4, episodes_per_house=6, frame_size=SIZE, min_target_pixels=12)


sim = module_sim(CONFIG.sim_config())


@pytest.fixture(scope="module")
def shard(sim):
    return generate_shard(SCENE, CONFIG, sim)


@pytest.fixture(scope="module")
def episodes(shard):
    return bc_episodes(ShardReader([shard]))


def _steps(shard, eid):
    return sorted((s for s in shard.steps if s["episode_id"] == eid), key=lambda s: s["step_index"])


def _replayed_labels(sim, states, goal: Goal) -> list[Action]:
    """A fresh follower asked at each state in order (as a rollout asks it): the independent labels."""
    follower = ShortestPathFollower(sim)
    return [follower.next_action(s, goal.position, goal.radius) for s in states]


class ScriptedPolicy:
    """A policy of its own: random turns and moves from its own generator, STOP at `stop_at`; logs its calls."""

    def __init__(self, seed: int, stop_at: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.stop_at = stop_at
        self.actions: list[Action] = []
        self.frames: list[np.ndarray] = []

    def __call__(self, obs) -> Action:
        self.frames.append(obs.rgb.copy())
        a = Action.STOP if len(self.actions) == self.stop_at else Action(int(self.rng.choice([1, 1, 2, 3])))
        self.actions.append(a)
        return a


# ----------------------------------------------------------------------------- the shard
def test_shard_rows_follow_the_store_contract(shard, tmp_path) -> None:
    assert len(shard.episodes) >= 3
    assert all(tuple(r) == EPISODE_COLUMNS for r in shard.episodes)
    assert all(tuple(r) == STEP_COLUMNS for r in shard.steps)
    assert all(tuple(r) == SAMPLE_COLUMNS for r in shard.samples)
    for row in shard.episodes:
        eid, n = row["episode_id"], row["num_steps"]
        assert row["pipeline"] == PIPELINE and row["scene_id"] == SCENE and row["split"] == "train"
        assert shard.frames[eid].shape == (n, SIZE, SIZE, 3) and shard.frames[eid].dtype == np.uint8
        assert [s["step_index"] for s in _steps(shard, eid)] == list(range(n))
        samples = [s for s in shard.samples if s["episode_id"] == eid]
        assert len(samples) == 2 * n  # both instruction sources, sharing the episode's frames
        info = json.loads(row["info_json"])
        for s in samples:
            extra = json.loads(s["extra_json"])
            assert s["memory_frames"] == list(range(extra["step"] + 1))
            assert s["instruction"] == info["instructions"][extra["instruction_source"]]
            assert not extra["eval_only"] and extra["beta"] == 1.0 and extra["round"] == 0
        assert info["instructions"]["rnav"].startswith("move to the ")
    assert any(json.loads(r["info_json"])["instructions"]["vlmb"] != json.loads(r["info_json"])["instructions"]["rnav"]
               for r in shard.episodes)  # some sentences were enriched
    record = write_shard(tmp_path, shard)  # the store's own cross-table checks accept it
    assert record["samples"] == len(shard.samples) and record["frames"] == len(shard.steps)


def test_every_label_is_the_followers_action_from_its_state(sim, shard) -> None:
    for row in shard.episodes:
        eid = row["episode_id"]
        episode = json.loads(row["info_json"])["episode"]
        goal = Goal(tuple(episode["goals"][0]["position"]), float(episode["goals"][0]["radius"]))
        steps = _steps(shard, eid)
        states = [AgentState((s["x"], s["y"], s["z"]), s["heading"]) for s in steps]
        labels = [int(a) for a in _replayed_labels(sim, states, goal)]
        for source in ("rnav", "vlmb"):
            got = [s["target_action"] for s in shard.samples if s["episode_id"] == eid
                   and json.loads(s["extra_json"])["instruction_source"] == source]
            assert got == labels
        assert [s["action"] for s in steps] == labels  # beta = 1: the label is what was executed
        # the recorded frame is what the simulator shows at the recorded state
        for t in (0, len(steps) - 1):
            assert np.array_equal(sim.set_state(states[t]).rgb, shard.frames[eid][t])


def test_the_expert_reaches_every_goal(sim, shard, episodes) -> None:
    assert len(episodes) == len(shard.episodes) >= 3
    for item in episodes:
        steps = _steps(shard, item.episode.episode_id)
        goal = item.episode.goals[0]
        assert steps[-1]["action"] == int(Action.STOP)
        last = (steps[-1]["x"], steps[-1]["y"], steps[-1]["z"])
        assert sim.geodesic_distance(last, goal.position) <= goal.radius  # SR = 1
        assert json.loads(next(r for r in shard.episodes if r["episode_id"] == item.episode.episode_id)
                          ["info_json"])["success"]


def test_a_stop_radius_makes_the_follower_stop_that_much_deeper(sim, shard, episodes) -> None:
    """stop_radius 2 m: the same episodes (their 3 m goal kept in the rows), each rollout ending within 2 m,
    and longer by the steps from the 3 m edge inward."""
    deeper = generate_shard(SCENE, dataclasses.replace(CONFIG, stop_radius=2.0), sim)
    ids = [item.episode.episode_id for item in episodes]
    assert sorted(r["episode_id"] for r in deeper.episodes) == sorted(ids)
    longer = 0
    for item in bc_episodes(ShardReader([deeper])):
        goal = item.episode.goals[0]
        assert goal.radius == 3.0  # the episode is the evaluation's; only its labels stop deeper
        steps = _steps(deeper, item.episode.episode_id)
        last = (steps[-1]["x"], steps[-1]["y"], steps[-1]["z"])
        assert steps[-1]["action"] == int(Action.STOP) and sim.geodesic_distance(last, goal.position) <= 2.0
        longer += len(steps) > len(_steps(shard, item.episode.episode_id))
    assert longer >= 1
    with pytest.raises(NavmemError, match="stop_radius"):
        BcConfig(stop_radius=-1.0)


def test_generation_is_deterministic(sim, shard) -> None:
    again = generate_shard(SCENE, CONFIG, sim)
    assert again.episodes == shard.episodes and again.steps == shard.steps and again.samples == shard.samples
    assert set(again.frames) == set(shard.frames)
    assert all(np.array_equal(again.frames[k], shard.frames[k]) for k in shard.frames)
    assert again.rejected == shard.rejected


# ----------------------------------------------------------------------------- DAgger
def test_beta_one_is_pure_behaviour_cloning(sim, episodes) -> None:
    episode = episodes[0].episode
    bc = expert_rollout(sim, episode)
    mixed = dagger_rollout(sim, episode, ScriptedPolicy(1, stop_at=3), 1.0, np.random.default_rng(7))
    assert mixed.executed == mixed.labels == bc.labels
    assert mixed.states == bc.states and all(np.array_equal(a, b) for a, b in zip(mixed.frames, bc.frames))
    # and it is the follower's own motion-model plan, computed without the simulator
    follower = ShortestPathFollower(sim)
    start = bc.states[0]
    actions, states = follower.rollout(start, episode.goals[0].position, episode.goals[0].radius)
    assert bc.labels == actions and bc.states == states[: len(actions)]
    assert bc.success


def test_beta_zero_follows_the_policy_and_labels_every_state(sim, episodes) -> None:
    episode = episodes[1].episode
    policy = ScriptedPolicy(3, stop_at=14)
    r = dagger_rollout(sim, episode, policy, 0.0, np.random.default_rng(0))
    assert r.executed == policy.actions and len(r.executed) == 15 and r.stopped
    assert all(np.array_equal(a, b) for a, b in zip(policy.frames, r.frames))  # it saw every frame
    motion = MotionModel(sim.navgrid, sim.config.forward_step, sim.config.turn_deg)
    state = r.states[0]
    for t, action in enumerate(r.executed[:-1]):
        state, _ = motion.step(state, action)
        assert r.states[t + 1] == state
    assert r.labels == _replayed_labels(sim, r.states, episode.goals[0])
    assert r.labels != r.executed


def test_beta_mixes_by_one_uniform_per_step(sim, episodes) -> None:
    episode = episodes[0].episode
    policy = ScriptedPolicy(5, stop_at=40)
    r = dagger_rollout(sim, episode, policy, 0.5, np.random.default_rng(11))
    draws = np.random.default_rng(11).random(len(r.executed))
    expected = [lab if u < 0.5 else pol for lab, pol, u in zip(r.labels, policy.actions, draws)]
    assert r.executed == expected
    assert 0 < sum(d < 0.5 for d in draws) < len(draws)  # both sources were used
    assert r.labels == _replayed_labels(sim, r.states, episode.goals[0])
    again = dagger_rollout(sim, episode, ScriptedPolicy(5, stop_at=40), 0.5, np.random.default_rng(11))
    assert again.executed == r.executed and again.states == r.states


def test_dagger_beta_schedule() -> None:
    assert dagger_beta(0.5, 0) == 1.0 and dagger_beta(0.5, 3) == 0.125 and dagger_beta(1.0, 9) == 1.0
    assert dagger_beta(0.0, 0) == 0.0  # p = 0 means no expert at all, also in round 0
    with pytest.raises(NavmemError, match="p must lie in"):
        dagger_beta(1.5, 1)
    with pytest.raises(NavmemError, match="round must be"):
        dagger_beta(0.5, -1)


def test_dagger_shard_labels_policy_states(sim, episodes) -> None:
    scene_items = [e for e in episodes if e.episode.scene_id == SCENE][:2]
    config = dataclasses.replace(CONFIG, instructions="vlmb", step_cap=30)
    seen: list[str] = []

    def make_policy(ep):
        seen.append(ep.instruction)
        return ScriptedPolicy(len(seen), stop_at=25)

    shard = dagger_shard(SCENE, scene_items, config, sim, make_policy, round_index=1, p=0.5)
    assert seen == [e.instructions["vlmb"] for e in scene_items]
    assert [r["episode_id"] for r in shard.episodes] == [f"{e.episode.episode_id}_vlmb_r1" for e in scene_items]
    for row, item in zip(shard.episodes, scene_items):
        steps = _steps(shard, row["episode_id"])
        states = [AgentState((s["x"], s["y"], s["z"]), s["heading"]) for s in steps]
        labels = [s["target_action"] for s in shard.samples if s["episode_id"] == row["episode_id"]]
        assert labels == [int(a) for a in _replayed_labels(sim, states, item.episode.goals[0])]
        assert json.loads(row["info_json"])["beta"] == 0.5
    assert bc_episodes(ShardReader([shard])) == []  # DAgger rows are not round-0 episodes


def test_composed_and_eval_only_episodes_are_refused(sim, episodes) -> None:
    base = episodes[0].episode
    composed = dataclasses.replace(base, goals=base.goals + base.goals, instruction="a, then b")
    with pytest.raises(NavmemError, match="evaluation-only"):
        check_trainable(composed)
    with pytest.raises(NavmemError, match="evaluation-only"):
        expert_rollout(sim, composed)
    with pytest.raises(NavmemError, match="eval_only"):
        dagger_rollout(sim, dataclasses.replace(base, info={"eval_only": True}), None, 1.0, np.random.default_rng(0))
    with pytest.raises(NavmemError, match="no policy"):
        dagger_rollout(sim, base, None, 0.5, np.random.default_rng(0))
    assert all(f.name != "segments" for f in dataclasses.fields(BcConfig))  # no way to ask for chains


def test_config_errors() -> None:
    with pytest.raises(NavmemError, match="instructions 'r2r'"):
        BcConfig(instructions="r2r")
    with pytest.raises(NavmemError, match="step_cap must be >= 1"):
        BcConfig(step_cap=0)
    with pytest.raises(NavmemError, match="unknown enricher"):
        BcConfig(enricher="oracle")
    with pytest.raises(NavmemError, match=r"unknown field\(s\) \['segments'\]"):
        BcConfig.from_dict({"segments": 2})
    assert BcConfig.from_dict(dataclasses.asdict(CONFIG)) == CONFIG
    assert BcConfig(cross_validate=False).vlmb_config().filters == ()


# ----------------------------------------------------------------------------- inflection weighting
def test_inflection_flags_weights_and_coefficient() -> None:
    labels = [2, 2, 1, 1, 1, 3, 1, 0]
    assert inflection_flags(labels).tolist() == [True, False, True, False, False, True, True, True]
    assert inflection_flags([]).tolist() == []
    assert inflection_weights([True, False, True], 3.2).tolist() == [3.2, 1.0, 3.2]
    assert inflection_coefficient(inflection_flags(labels)) == 8 / 5
    with pytest.raises(NavmemError, match="inflection weight"):
        inflection_weights([True], 0.0)


def test_weighted_loss_is_vlnce_normalisation() -> None:
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(7, 4, generator=g)
    actions = torch.tensor([1, 1, 2, 0, 3, 3, 0])
    episodes = ["a", "a", "a", "b", "b", "b", "b"]
    weights = torch.tensor([3.0, 1.0, 3.0, 3.0, 3.0, 1.0, 3.0])
    ce = [-torch.log_softmax(logits[i], 0)[actions[i]] for i in range(7)]
    per_traj = [sum(weights[i] * ce[i] for i in idx) / sum(weights[i] for i in idx) for idx in ([0, 1, 2], [3, 4, 5, 6])]
    expected = (per_traj[0] + per_traj[1]) / 2
    assert torch.allclose(weighted_action_loss(logits, actions, weights, episodes), expected, atol=1e-6)
    one_group = sum(weights[i] * ce[i] for i in range(7)) / weights.sum()
    assert torch.allclose(weighted_action_loss(logits, actions, weights), one_group, atol=1e-6)
    assert torch.allclose(weighted_action_loss(logits, actions), F.cross_entropy(logits, actions), atol=1e-6)


# ----------------------------------------------------------------------------- the loader
def test_dataset_items_frames_and_weights(shard) -> None:
    reader = ShardReader([shard])
    ds = ImitationDataset(reader, inflection_weight=3.0)
    assert len(ds) == len(shard.samples)
    for i in (0, len(ds) // 2, len(ds) - 1):
        item, row = ds[i], shard.samples[i]
        extra = json.loads(row["extra_json"])
        assert item["sample_id"] == row["sample_id"] and item["action"] == row["target_action"]
        assert item["step"] == extra["step"] and item["inflection"] == extra["inflection"]
        assert item["weight"] == (3.0 if extra["inflection"] else 1.0)
        assert item["frame_ids"] == [(row["episode_id"], t) for t in range(extra["step"] + 1)]
        assert all(np.array_equal(f, shard.frames[row["episode_id"]][t]) for f, (_, t) in zip(item["frames"], item["frame_ids"]))
    flags = [json.loads(s["extra_json"])["inflection"] for s in shard.samples]
    assert ImitationDataset(reader, inflection_weight="auto").inflection_weight == len(flags) / sum(flags)
    short = ImitationDataset(reader, max_history=2, sources=("rnav",))
    assert len(short) == len(shard.samples) // 2 and all(len(short[i]["frames"]) <= 2 for i in range(len(short)))
    with pytest.raises(NavmemError, match="no imitation samples"):
        ImitationDataset(reader, splits=("val_unseen",))


def test_sampler_covers_each_sample_once_in_a_seeded_order(shard) -> None:
    ds = ImitationDataset(ShardReader([shard]))
    sampler = EpisodeBatchSampler(ds.episode_ids(), batch_size=8, episodes_per_batch=2, seed=3)
    e0, e1 = sampler.batches(0), sampler.batches(1)
    assert sorted(i for b in e0 for i in b) == list(range(len(ds)))
    assert len(e0) == sampler.batches_per_epoch() and all(len(b) == 8 for b in e0[:-1])
    assert e0 == EpisodeBatchSampler(ds.episode_ids(), 8, 2, seed=3).batches(0) and e0 != e1
    assert e0 != EpisodeBatchSampler(ds.episode_ids(), 8, 2, seed=4).batches(0)


def test_batches_come_from_few_episodes() -> None:
    ids = [f"ep{e}" for e in range(12) for _ in range(40)]  # 12 episodes of 40 samples
    sampler = EpisodeBatchSampler(ids, batch_size=16, episodes_per_batch=2, seed=0)
    spans = [len({ids[i] for i in b}) for b in sampler.batches(0)]
    assert max(spans) <= 3 and np.mean(spans) < 2.6
    # uniform shuffling would put ~9 of the 12 episodes in every batch of 16
    assert np.mean(spans) < 0.5 * np.mean([len(set(np.random.default_rng(k).choice(ids, 16))) for k in range(20)])


def test_resume_from_a_position_yields_the_remaining_batches(shard) -> None:
    ds = ImitationDataset(ShardReader([shard]))
    full = EpisodeBatchSampler(ds.episode_ids(), batch_size=6, episodes_per_batch=2, seed=1)
    run = list(full) + list(full)  # two epochs, uninterrupted
    assert full.state_dict() == {"epoch": 2, "offset": 0}
    per_epoch = full.batches_per_epoch()
    for consumed in (0, 3, per_epoch - 1, per_epoch + 2):
        resumed = EpisodeBatchSampler(ds.episode_ids(), batch_size=6, episodes_per_batch=2, seed=1)
        resumed.load_state_dict({"epoch": consumed // per_epoch, "offset": consumed % per_epoch})
        tail = list(resumed)
        if consumed < per_epoch:
            tail += list(resumed)
        assert tail == run[consumed:]
    with pytest.raises(NavmemError, match="out of range"):
        full.set_position(0, per_epoch + 1)


def test_collator_shares_frames_by_id(shard) -> None:
    ds = ImitationDataset(ShardReader([shard]))
    sampler = EpisodeBatchSampler(ds.episode_ids(), batch_size=8, episodes_per_batch=2, seed=0)
    loader = torch.utils.data.DataLoader(ds, batch_sampler=sampler, collate_fn=collate_imitation)
    batch = next(iter(loader))
    items = [ds[i] for i in sampler.batches(0)[0]]
    total = sum(len(it["frames"]) for it in items)
    assert batch["frames"].shape[0] == len(set(batch["frame_ids"])) < total
    for b, it in enumerate(items):
        assert [batch["frame_ids"][k] for k in batch["history"][b].tolist()] == it["frame_ids"]
        assert all(np.array_equal(batch["frames"][k].numpy(), f) for k, f in zip(batch["history"][b].tolist(), it["frames"]))
    assert batch["actions"].tolist() == [it["action"] for it in items]
    assert batch["episode_ids"] == [it["episode_id"] for it in items]


def test_bc_episodes_round_trip(shard, episodes) -> None:
    assert [e.episode.episode_id for e in episodes] == [r["episode_id"] for r in shard.episodes]
    for item, row in zip(episodes, shard.episodes):
        assert isinstance(item, BcEpisode) and len(item.episode.goals) == 1
        assert item.with_source("rnav").instruction == json.loads(row["info_json"])["instructions"]["rnav"]


def test_dataset_over_arrow_tables_and_chained_rounds(sim, shard, episodes) -> None:
    import pyarrow as pa

    class ArrowReader:  # the store's Dataset serves pyarrow tables
        samples = pa.Table.from_pylist(shard.samples)
        episodes = pa.Table.from_pylist(shard.episodes)
        steps = pa.Table.from_pylist(shard.steps)

        def frames(self, episode_id, indices):
            return shard.frames[episode_id][list(indices)]

    arrow = ImitationDataset(ArrowReader())
    plain = ImitationDataset(ShardReader([shard]))
    assert [arrow[i]["frame_ids"] for i in range(len(arrow))] == [plain[i]["frame_ids"] for i in range(len(plain))]
    config = dataclasses.replace(CONFIG, instructions="rnav", step_cap=20)
    round1 = dagger_shard(SCENE, episodes[:2], config, sim, lambda ep: ScriptedPolicy(0, stop_at=15), 1, 0.5)
    chained = ImitationDataset(ChainedReader([ArrowReader(), ShardReader([round1])]))
    assert len(chained) == len(shard.samples) + len(round1.samples)
    last = chained[len(chained) - 1]
    assert last["episode_id"].endswith("_rnav_r1")
    assert np.array_equal(last["frames"][-1], round1.frames[last["episode_id"]][last["step"]])
    with pytest.raises(NavmemError, match="appears in two"):
        ChainedReader([ShardReader([shard]), ArrowReader()])


def test_dagger_with_an_agent(sim, episodes) -> None:
    config = dataclasses.replace(CONFIG, instructions="vlmb", step_cap=12)
    make = agent_policy(RandomAgent(seed=2, p_stop=0.0))
    first = dagger_shard(SCENE, episodes[:1], config, sim, make, round_index=2, p=0.0)  # beta = 0: the agent drives
    again = dagger_shard(SCENE, episodes[:1], config, sim, agent_policy(RandomAgent(seed=2, p_stop=0.0)), 2, 0.0)
    assert first.steps == again.steps and first.samples == again.samples
    steps = _steps(first, first.episodes[0]["episode_id"])
    assert len(steps) == 12  # the step cap: a random agent that never stops
    states = [AgentState((s["x"], s["y"], s["z"]), s["heading"]) for s in steps]
    assert [s["target_action"] for s in first.samples] == [int(a) for a in _replayed_labels(sim, states, episodes[0].episode.goals[0])]
