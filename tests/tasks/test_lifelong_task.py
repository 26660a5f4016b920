"""The embedded lifelong benchmark: sub-task kinds, counts, distances, goal images and revisit flags."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navmem.episode import load_episodes
from navmem.errors import NavmemError
from navmem.files import decode_png
from navmem.sim.base import AgentState, SimConfig, quaternion_to_heading
from navmem.sim.embedded import EmbeddedSimulator
from navmem.sim.follower import ShortestPathFollower
from navmem.tasks.goals import GOAL_KINDS, IMAGE_INSTRUCTION
from navmem.tasks.lifelong import LifelongTaskConfig, sample_lifelong, write_lifelong_dataset

CONFIG = LifelongTaskConfig(size=64, min_subtasks=4, max_subtasks=6, revisit_share=0.5)


@pytest.fixture(scope="module")
def sampled():
    return sample_lifelong([4, 9, 14], 2, seed=1, config=CONFIG)


@pytest.fixture(scope="module")
def sim():
    s = EmbeddedSimulator(config=SimConfig(width=64, height=64))
    yield s
    s.close()


def test_counts_kinds_and_distances(sampled, sim) -> None:
    assert len(sampled.episodes) == 6
    for e in sampled.episodes:
        subs = e.info["subtasks"]
        assert CONFIG.min_subtasks <= len(e.goals) == len(subs) <= CONFIG.max_subtasks
        kinds = [s["kind"] for s in subs]
        first = GOAL_KINDS.index(kinds[0])
        assert kinds == [GOAL_KINDS[(first + j) % 3] for j in range(len(kinds))]  # cycled in order
        assert subs[0]["revisit"] is False  # nothing was seen before the first
        for goal, sub in zip(e.goals, subs):
            assert goal.radius == 1.0
            assert CONFIG.min_distance <= goal.geodesic_distance <= CONFIG.max_distance
            if sub["kind"] == "category":
                assert goal.object_id is None and goal.instruction == f"find a{'n' if goal.category[0] in 'aeiou' else ''} {goal.category}"
            else:
                assert [goal.object_id] == sub["object_ids"]
        assert e.geodesic_distance == pytest.approx(sum(g.geodesic_distance for g in e.goals))


def test_description_goals_state_true_facts(sampled, sim) -> None:
    for e in sampled.episodes:
        sim.load_scene(e.scene_id)
        graph = sim.scene_graph()
        for goal, sub in zip(e.goals, e.info["subtasks"]):
            if sub["kind"] != "description":
                continue
            obj = graph.object(goal.object_id)
            facts = sub["facts"]
            assert (facts["color"], facts["material"]) == (obj.color_name, obj.material_name)
            assert facts["room"] == graph.room(obj.room_id).kind
            assert obj.category in goal.instruction and facts["room"] in goal.instruction


def test_image_goals_show_their_object_and_are_written(sampled, sim, tmp_path) -> None:
    write_lifelong_dataset(tmp_path, sampled)
    seen_images = 0
    for e in sampled.episodes:
        sim.load_scene(e.scene_id)
        for j, (goal, sub) in enumerate(zip(e.goals, e.info["subtasks"])):
            if sub["kind"] != "image":
                assert "image" not in sub
                continue
            seen_images += 1
            assert goal.instruction == IMAGE_INSTRUCTION
            x, y, z, h = sub["image_pose"]
            obs = sim.set_state(AgentState((x, y, z), h))
            assert np.mean(obs.semantic == goal.object_id) >= CONFIG.min_image_fraction
            path = tmp_path / sub["image"]
            assert np.array_equal(decode_png(path.read_bytes(), str(path)), obs.rgb)  # the file is that view
    assert seen_images > 0
    assert len(load_episodes(tmp_path / "episodes.json.gz")) == 6


def test_revisit_flags_follow_the_oracle_walk(sampled, sim) -> None:
    """Replay the walk here: a revisit's target was in view before its sub-task began, a first visit's was not."""
    flags = []
    for e in sampled.episodes:
        sim.load_scene(e.scene_id)
        follower = ShortestPathFollower(sim)
        state = AgentState(tuple(e.start_position), quaternion_to_heading(e.start_rotation))
        seen: set[int] = set()

        def look(s: AgentState) -> None:
            sem = sim.set_state(s).semantic
            ids, counts = np.unique(sem[sem >= 0], return_counts=True)
            seen.update(int(i) for i, c in zip(ids, counts) if c >= math.ceil(CONFIG.min_target_fraction * sem.size))

        look(state)
        for goal, sub in zip(e.goals, e.info["subtasks"]):
            before = bool(seen & set(sub["object_ids"]))  # the targets: every instance of a category goal
            assert sub["revisit"] == before, (e.episode_id, sub)
            flags.append(before)
            _, states = follower.rollout(state, goal.position, CONFIG.success_radius / 2, CONFIG.oracle_step_cap)
            for s in states[1:]:
                look(s)
            state = states[-1]
            assert sim.geodesic_distance(state.position, list(goal.view_points)) <= goal.radius
    assert any(flags) and not all(flags)


def test_bad_settings_are_refused() -> None:
    with pytest.raises(NavmemError, match="sub-task counts"):
        LifelongTaskConfig(min_subtasks=0)
    with pytest.raises(NavmemError, match="sub-task counts"):
        LifelongTaskConfig(min_subtasks=6, max_subtasks=5)
    with pytest.raises(NavmemError, match="goal kinds"):
        LifelongTaskConfig(goal_kinds=("smell",))
