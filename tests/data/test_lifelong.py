"""The lifelong pipeline: exact memory lengths, window-consistent labels, the filter, no reset, determinism."""

from __future__ import annotations

import json
import math
from collections import Counter

import numpy as np
import pytest
from data_helpers import episode_steps, module_sim, visible_objects

from navmem.data.pipelines.lifelong import LifelongConfig, generate_shard
from navmem.data.store.shard import SAMPLE_COLUMNS
from navmem.errors import NavmemError
from navmem.policies.coordinates import parse_coordinate
from navmem.scene.house import scene_id_for_seed
from navmem.sim.base import SimConfig
from navmem.tasks.goals import snap_goal

SIZE = 32  # cheap frames: the 500-step memories need long trajectories
HOUSE = 4
LONG = LifelongConfig(seed=0, episodes_per_house=1, size=SIZE, min_subtasks=10, max_subtasks=10)
SHORT = LifelongConfig(seed=2, episodes_per_house=1, size=SIZE, min_subtasks=5, max_subtasks=5,
                       memory_lengths=(50, 100, 200, 500), max_samples_per_length=3, max_steps_per_subtask=60)


sim = module_sim(SimConfig(width=SIZE, height=SIZE))


@pytest.fixture(scope="module")
def long_shard(sim):
    return generate_shard(scene_id_for_seed(HOUSE), LONG, sim)


@pytest.fixture(scope="module")
def short_shard(sim):
    return generate_shard(scene_id_for_seed(9), SHORT, sim)


def test_every_requested_memory_length_is_exact(long_shard) -> None:
    (ep,) = long_shard.episodes
    assert ep["num_steps"] >= 500  # the config is chosen so that all four subsets exist
    steps = episode_steps(long_shard, ep["episode_id"])
    step_frames = [s["frame_index"] for s in steps]
    lengths = Counter()
    for s in long_shard.samples:
        assert sorted(s) == sorted(SAMPLE_COLUMNS) and s["pipeline"] == "lifelong"
        e = json.loads(s["extra_json"])
        n = e["memory_length"]
        lengths[n] += 1
        assert len(s["memory_frames"]) == n
        t = e["decision_step"]
        assert e["window_start"] == t - n + 1 >= 0
        # The last n steps' frames up to and including the decision step, oldest first (no goal images).
        assert s["memory_frames"] == step_frames[t - n + 1: t + 1]
    assert set(lengths) == {50, 100, 200, 500}
    assert all(c <= LONG.max_samples_per_length for c in lengths.values())


def test_labels_are_consistent_with_the_window(sim, long_shard) -> None:
    """Target answers: a window frame shows that target and the answer is within 0.5 m of its snapped
    point; frontier answers: no window frame shows any target of the sub-task."""
    sim.load_scene(f"house_{HOUSE:05d}")
    (ep,) = long_shard.episodes
    steps = episode_steps(long_shard, ep["episode_id"])
    by_frame = {s["frame_index"]: s for s in steps}
    min_px = max(1, math.ceil(LONG.min_target_fraction * SIZE * SIZE))
    visible: dict[int, set[int]] = {}
    kinds = Counter()
    for s in long_shard.samples:
        e = json.loads(s["extra_json"])
        seen = set()
        for fi in s["memory_frames"]:
            if fi not in visible:
                visible[fi] = visible_objects(sim, by_frame[fi], min_px)
            seen |= visible[fi]
        targets = set(e["goal_object_ids"])
        kinds[s["answer_kind"]] += 1
        parsed = parse_coordinate(s["answer"])
        assert parsed.ok and parsed.kind == s["answer_kind"]
        if s["answer_kind"] == "target":
            assert e["target_object_id"] in targets & seen
            p = snap_goal(sim, sim.house.object(e["target_object_id"]))
            assert math.hypot(parsed.x - p[0], parsed.y - p[2]) <= 0.5
        else:
            assert not (targets & seen)
            assert e["frontiers"] and 0 <= e["chosen"] < len(e["frontiers"])
    assert kinds["target"] and kinds["frontier"]


def test_one_run_without_reset(long_shard) -> None:
    """Sub-tasks follow each other in one trajectory: consecutive poses are at most one step apart."""
    (ep,) = long_shard.episodes
    info = json.loads(ep["info_json"])
    assert len(info["subtasks"]) == 10
    assert ep["instruction"] == "; ".join(s["instruction"] for s in info["subtasks"])
    firsts = [s["first_step"] for s in info["subtasks"]]
    assert firsts == sorted(firsts) and firsts[0] > 0
    steps = episode_steps(long_shard, ep["episode_id"])
    for a, b in zip(steps, steps[1:]):
        assert math.hypot(b["x"] - a["x"], b["z"] - a["z"]) <= 0.25 + 1e-6
    frames = long_shard.frames[ep["episode_id"]]
    images = [s["goal_image_frame"] for s in info["subtasks"] if s["kind"] == "image"]
    assert images and len(frames) == len(steps) + len(images)
    assert not set(images) & {s["frame_index"] for s in steps}
    sample_images = {s["goal_image_frame"] for s in long_shard.samples if s["goal_kind"] == "image"}
    assert sample_images <= set(images)


def test_short_trajectories_do_not_reach_long_memories(short_shard) -> None:
    (ep,) = short_shard.episodes
    n = ep["num_steps"]
    assert n < 500
    lengths = Counter(json.loads(s["extra_json"])["memory_length"] for s in short_shard.samples)
    assert all(length <= n for length in lengths)
    assert short_shard.rejected["memory 500: trajectory shorter"] == 1
    assert all(c <= SHORT.max_samples_per_length for c in lengths.values())
    assert short_shard.rejected["memory 50: over cap"] > 0


def test_same_config_same_shard(sim) -> None:
    cfg = LifelongConfig(seed=4, size=SIZE, min_subtasks=5, max_subtasks=5, memory_lengths=(50, 100),
                         max_steps_per_subtask=80)
    a, b = generate_shard(scene_id_for_seed(9), cfg, sim), generate_shard(scene_id_for_seed(9), cfg, sim)
    assert (a.episodes, a.steps, a.samples, a.rejected) == (b.episodes, b.steps, b.samples, b.rejected)
    assert all(np.array_equal(a.frames[k], b.frames[k]) for k in a.frames)


@pytest.mark.parametrize("bad, match", [
    ({"min_subtasks": 6, "max_subtasks": 5}, "min_subtasks"),
    ({"memory_lengths": (50, 0)}, "memory_lengths"),
    ({"max_samples_per_length": 0}, "max_samples_per_length"),
    ({"size": 64}, "size=64"),
])
def test_bad_configs_are_rejected(sim, bad: dict, match: str) -> None:
    with pytest.raises(NavmemError, match=match):  # refused at construction, or by the simulator check
        generate_shard(scene_id_for_seed(HOUSE), LifelongConfig(**{"size": SIZE, **bad}), sim)


@pytest.mark.parametrize("changes, expected", [
    ({"max_steps_per_subtask": 0}, "LifelongConfig: max_steps_per_subtask must be >= 1"),
    ({"episodes_per_house": 0}, "episodes_per_house must be >= 1"),
    ({"memory_lengths": (5000,), "max_subtasks": 2, "min_subtasks": 1, "max_steps_per_subtask": 100},
     "the shortest memory length 5000 exceeds the most steps an episode can have"),
    ({"min_distance": float("nan")}, "min_distance must be a finite distance"),
], ids=["step-cap-0", "no-episodes", "memory-longer-than-any-episode", "nan-distance"])
def test_lifelong_configs_that_cannot_yield_a_sample_are_refused(changes: dict, expected: str) -> None:
    with pytest.raises(NavmemError) as info:
        LifelongConfig(**changes)
    assert expected in str(info.value) and "\n" not in str(info.value)
