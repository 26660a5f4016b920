"""The vlmb pipeline's shard: columns, steps replayed independently in the simulator, samples, chains, chat, determinism."""

from __future__ import annotations

import json
import re
from dataclasses import asdict

import numpy as np
import pytest
from chat_server import ChatServer
from data_helpers import module_sim

from navmem.data.chat import ChatSettings
from navmem.data.pipelines.enrich import rule_violation
from navmem.data.store.shard import EPISODE_COLUMNS, SAMPLE_COLUMNS, STEP_COLUMNS
from navmem.data.pipelines.validate import VALIDATOR_SYSTEM
from navmem.data.pipelines.vlmb import VlmbConfig, episode_from_row, generate_shard, shard_summary
from navmem.errors import NavmemError
from navmem.scene.house import scene_id_for_seed
from navmem.sim.base import Action, SimConfig
from navmem.sim.embedded import EmbeddedSimulator

SIZE = 64
HOUSE = 3
SINGLE = VlmbConfig(seed=4, episodes_per_house=6, segments=1, frame_size=SIZE, min_target_pixels=12)
CHAIN = VlmbConfig(seed=4, episodes_per_house=3, segments=2, frame_size=SIZE, min_target_pixels=12)


sim = module_sim(SINGLE.sim_config())


@pytest.fixture(scope="module")
def single(sim):
    return generate_shard(scene_id_for_seed(HOUSE), SINGLE, sim)


@pytest.fixture(scope="module")
def chain(sim):
    return generate_shard(scene_id_for_seed(HOUSE), CHAIN, sim)


def test_columns_and_counts(single, chain) -> None:
    for shard in (single, chain):
        assert shard.scene_id == scene_id_for_seed(HOUSE) and shard.episodes
        assert all(tuple(r) == EPISODE_COLUMNS for r in shard.episodes)
        assert all(tuple(r) == STEP_COLUMNS for r in shard.steps)
        assert all(tuple(r) == SAMPLE_COLUMNS for r in shard.samples)
        assert sum(r["num_steps"] for r in shard.episodes) == len(shard.steps) == len(shard.samples)
        assert set(shard.frames) == {r["episode_id"] for r in shard.episodes}
        assert len({r["episode_id"] for r in shard.episodes}) == len(shard.episodes)
        for r in shard.episodes:
            f = shard.frames[r["episode_id"]]
            assert f.shape == (r["num_steps"], SIZE, SIZE, 3) and f.dtype == np.uint8
            assert r["pipeline"] == "vlmb" and r["split"] == "train" and r["scene_id"] == "house_00003"
        assert all(re.match(r"^(stage1|enrich|validate|replay): ", k) for k in shard.rejected)
        assert any(k.startswith("stage1: ") for k in shard.rejected)
        summary = shard_summary(shard)
        assert summary.kept == len(shard.episodes) and summary.rejected == shard.rejected


def test_steps_replay_in_the_simulator(sim, single, chain) -> None:
    """Stepping the simulator from the episode start with the recorded actions gives the recorded poses and frames."""
    for shard in (single, chain):
        for row in shard.episodes:
            episode = episode_from_row(row)
            steps = [s for s in shard.steps if s["episode_id"] == row["episode_id"]]
            info = json.loads(row["info_json"])
            obs = sim.reset(episode)
            for s in steps:
                assert (s["x"], s["y"], s["z"]) == pytest.approx(obs.state.position, abs=1e-9)
                assert s["heading"] == pytest.approx(obs.state.heading, abs=1e-9)
                assert np.array_equal(shard.frames[row["episode_id"]][s["frame_index"]], obs.rgb)
                obs = sim.step(Action(s["action"]))
            # every segment ends with STOP inside its goal's radius
            ends = info["segment_start_steps"][1:] + [len(steps)]
            for goal, end in zip(episode.goals, ends):
                last = steps[end - 1]
                assert last["action"] == int(Action.STOP)
                assert sim.geodesic_distance((last["x"], last["y"], last["z"]), goal.position) <= goal.radius
            assert [s["step_index"] for s in steps] == list(range(len(steps)))


def test_samples_are_per_step_actions(single) -> None:
    steps = {(s["episode_id"], s["step_index"]): s for s in single.steps}
    instructions = {r["episode_id"]: r["instruction"] for r in single.episodes}
    for smp in single.samples:
        eid, k = smp["episode_id"], int(smp["sample_id"].rsplit("_", 1)[1])
        assert smp["answer_kind"] == "action" and smp["answer"] == "" and smp["answer_x"] is None
        assert smp["goal_kind"] == "moveto" and smp["goal_image_frame"] == -1
        assert smp["memory_frames"] == list(range(k + 1))
        assert smp["target_action"] == steps[(eid, k)]["action"]
        assert smp["instruction"] == instructions[eid]
        assert json.loads(smp["extra_json"])["eval_only"] is False
    assert len({s["sample_id"] for s in single.samples}) == len(single.samples)


def test_enriched_single_segment_instructions(single) -> None:
    for row in single.episodes:
        info = json.loads(row["info_json"])
        episode = episode_from_row(row)
        cat = episode.goals[0].category
        assert info["eval_only"] is False and info["base_instruction"] == f"move to the {cat}"
        assert rule_violation(row["instruction"], cat) is None
        assert episode.instruction == row["instruction"] == info["enrichments"][0]["sentence"]


def test_chains_are_composed_and_eval_only(chain) -> None:
    for row in chain.episodes:
        info = json.loads(row["info_json"])
        episode = episode_from_row(row)
        assert info["eval_only"] is True and info["stage"] == 3 and len(episode.goals) == 2
        assert row["instruction"] == ", then ".join(g.instruction for g in episode.goals)
        assert [e["sentence"] for e in info["enrichments"]] == [g.instruction for g in episode.goals]
    extras = [json.loads(s["extra_json"]) for s in chain.samples]
    assert all(e["eval_only"] for e in extras) and {e["segment"] for e in extras} == {0, 1}


def test_deterministic(sim, single) -> None:
    again = generate_shard(scene_id_for_seed(HOUSE), SINGLE, sim)
    assert again.episodes == single.episodes and again.steps == single.steps and again.samples == single.samples
    assert again.rejected == single.rejected
    assert all(np.array_equal(again.frames[k], v) for k, v in single.frames.items())


def test_frame_size_mismatch_is_an_error() -> None:
    other = EmbeddedSimulator(SimConfig(width=32, height=32))
    try:
        with pytest.raises(NavmemError, match="renders 32x32 but frame_size is 64"):
            generate_shard(scene_id_for_seed(HOUSE), SINGLE, other)
    finally:
        other.close()


def _responder(body: dict) -> str:
    system = body["messages"][0]["content"]
    if system == VALIDATOR_SYSTEM:
        return "yes"
    text = body["messages"][1]["content"][0]["text"]
    base = re.match(r"Base instruction: (.*)\n", text).group(1)
    return base[0].upper() + base[1:] + "."


def test_chat_pipeline_and_cached_rerun(sim, tmp_path) -> None:
    with ChatServer(default=_responder) as server:
        chat = ChatSettings(base_url=server.url, model="m", max_retries=0, cache_dir=str(tmp_path / "cache"))
        cfg = VlmbConfig(seed=4, episodes_per_house=3, frame_size=SIZE, enricher="chat", chat=chat, chat_filter=True,
                         min_target_pixels=12)
        first = generate_shard(scene_id_for_seed(HOUSE), cfg, sim)
        sent = len(server.requests)
        second = generate_shard(scene_id_for_seed(HOUSE), cfg, sim)
        assert len(server.requests) == sent  # the rerun is served from the cache
    assert first.episodes and first.episodes == second.episodes
    kinds = [r["messages"][0]["content"] == VALIDATOR_SYSTEM for r in server.requests]
    assert sum(kinds) == len(first.episodes)  # one validator question per kept single-segment episode
    for row in first.episodes:
        info = json.loads(row["info_json"])
        assert row["instruction"] == info["base_instruction"] and info["enrichments"][0]["source"] == "chat"


def test_config_round_trip_and_errors() -> None:
    cfg = VlmbConfig(seed=9, chat=ChatSettings(model="x"), filters=("too_small",))
    assert VlmbConfig.from_dict(json.loads(json.dumps(asdict(cfg)))) == cfg
    with pytest.raises(NavmemError, match="unknown field.*'colour'"):
        VlmbConfig.from_dict({"colour": 1})
    with pytest.raises(NavmemError, match="unknown enricher 'gpt'"):
        VlmbConfig(enricher="gpt")
    with pytest.raises(NavmemError, match="unknown validation filter"):
        VlmbConfig(filters=("nope",))
    with pytest.raises(NavmemError, match="episodes_per_house"):
        VlmbConfig(episodes_per_house=0)


@pytest.mark.parametrize("changes, expected", [
    ({"step_cap": 0}, "vlmb config: step_cap must be >= 1"),
    ({"attempts_per_episode": 0}, "vlmb config: attempts_per_episode must be >= 1"),
    ({"frame_size": 16, "min_target_pixels": 1000}, "min_target_pixels 1000 exceeds the 16x16 frame"),
    ({"min_visible_fraction": 1.5}, "must lie in [0, 1]"),
], ids=["step-cap-0", "no-attempts", "target-bigger-than-frame", "visible-fraction-over-1"])
def test_vlmb_configs_that_cannot_yield_a_sample_are_refused(changes: dict, expected: str) -> None:
    with pytest.raises(NavmemError) as info:
        VlmbConfig(**changes)
    assert expected in str(info.value) and "\n" not in str(info.value)
