"""Unplayable episodes (start off the map, goal unreachable) are refused before a run writes anything."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from navmem.episode import save_episodes
from navmem.errors import NavmemError
from navmem.eval.runner import EvalConfig, evaluate
from navmem.scene.generate import generate_house
from navmem.sim.base import SimConfig
from navmem.sim.grid_builders import grid_from_house
from navmem.sim.navgrid import NavGrid

from real_episodes import REAL_HOUSE_SEED, sample_real_episodes

SMALL = SimConfig(width=32, height=32)


def _other_island_point(grid: NavGrid) -> tuple[float, float, float] | None:
    """A navigable point off the largest island, or None when the house has a single island."""
    rows, cols = np.nonzero(grid.navigable & (grid.islands != grid.largest_island))
    return None if len(rows) == 0 else grid.cell_to_world(int(rows[0]), int(cols[0]))


def _run(tmp_path, episodes):
    path = tmp_path / "episodes.json.gz"
    save_episodes(path, episodes)
    with pytest.raises(NavmemError) as info:
        evaluate(path, tmp_path / "run", EvalConfig(agent="random", sim=SMALL))
    assert not (tmp_path / "run").exists()  # nothing written
    return str(info.value)


def test_start_off_the_map_is_refused_before_writing(tmp_path):
    episodes = sample_real_episodes(3, 0)
    x0, z0, _, _ = generate_house(REAL_HOUSE_SEED).bounds
    episodes[2] = dataclasses.replace(episodes[2], start_position=(x0 - 5.0, 0.0, z0 - 5.0))
    message = _run(tmp_path, episodes)
    assert "episode r002" in message and "off the navigable map" in message


def test_unreachable_goal_is_refused_before_writing(tmp_path):
    episodes = sample_real_episodes(2, 0)
    x0, z0, _, _ = generate_house(REAL_HOUSE_SEED).bounds
    # A goal far outside the house cannot be snapped onto the map: no walkable path reaches it.
    goal = dataclasses.replace(episodes[1].goals[0], position=(x0 - 20.0, 0.0, z0 - 20.0))
    episodes[1] = dataclasses.replace(episodes[1], goals=(goal,))
    message = _run(tmp_path, episodes)
    assert "episode r001" in message and "goal 0" in message and "unreachable" in message


def test_goal_on_another_island_is_unreachable(tmp_path):
    grid = grid_from_house(generate_house(REAL_HOUSE_SEED))
    point = _other_island_point(grid)
    if point is None:
        pytest.skip("this house has a single navigable island")
    episodes = sample_real_episodes(1, 0)
    episodes[0] = dataclasses.replace(episodes[0], goals=(dataclasses.replace(episodes[0].goals[0], position=point),))
    assert "unreachable" in _run(tmp_path, episodes)


def test_episodes_from_another_generator_version_are_refused(tmp_path):
    episodes = sample_real_episodes(2, 0)
    version = generate_house(REAL_HOUSE_SEED).generator["version"]
    episodes = [dataclasses.replace(e, info={**e.info, "house_generator_version": version}) for e in episodes]
    episodes[1] = dataclasses.replace(episodes[1], info={"house_generator_version": f"{version}-old"})
    message = _run(tmp_path, episodes)
    assert "episode r001" in message and "generator version" in message


def _with_goal(episode, **changes):
    return dataclasses.replace(episode, goals=(dataclasses.replace(episode.goals[0], **changes),))


def _furniture():
    return next(o for o in generate_house(REAL_HOUSE_SEED).objects if not o.is_structural)


@pytest.mark.parametrize("changes, expected", [
    ({"object_id": 99999, "category": "sofa"}, "episode r001: goal 0 names object 99999, which scene house_"),
    ("wrong-category", "is a 'submarine', but in scene house_"),
    ({"radius": 0.0}, "radius"),
    ({"radius": -1.0}, "radius"),
], ids=["object-of-another-scene", "wrong-category", "zero-radius", "negative-radius"])
def test_goals_are_checked_against_their_scene(tmp_path, changes, expected):
    """A goal naming an object the scene lacks, or the wrong category, or a radius <= 0: refused, nothing written."""
    episodes = sample_real_episodes(2, 0)
    if changes == "wrong-category":
        changes = {"object_id": _furniture().instance_id, "category": "submarine"}
    episodes[1] = _with_goal(episodes[1], **changes)
    message = _run(tmp_path, episodes)
    assert "\n" not in message and expected in message


def test_a_goal_with_its_true_object_passes_preflight():
    from navmem.eval.preflight import check_episodes_playable

    obj = _furniture()
    episodes = sample_real_episodes(1, 0)
    episodes[0] = _with_goal(episodes[0], object_id=obj.instance_id, category=obj.category)
    check_episodes_playable(episodes, SMALL)  # no error


@pytest.mark.parametrize("field, value", [
    ("start_position", (float("nan"), 0.0, 1.0)),
    ("goal_position", (1.0, 0.0, float("inf"))),
    ("radius", float("nan")),
], ids=["nan-start", "inf-goal", "nan-radius"])
def test_non_finite_numbers_are_refused_by_preflight(field, value):
    """Preflight refuses NaN and infinities itself (whatever reader made the episodes), naming the field."""
    from navmem.eval.preflight import check_episodes_playable

    episode = sample_real_episodes(1, 0)[0]
    if field == "start_position":
        episode = dataclasses.replace(episode, start_position=value)
    elif field == "goal_position":
        episode = _with_goal(episode, position=value)
    else:
        episode = _with_goal(episode, radius=value)
    with pytest.raises(NavmemError) as info:
        check_episodes_playable([episode], SMALL)
    message = str(info.value)
    assert "\n" not in message and f"episode {episode.episode_id}" in message
    assert ("start_position" if field == "start_position" else "goal 0") in message


def test_unknown_scene_is_refused_by_name():
    from navmem.eval.preflight import check_episodes_playable

    episode = dataclasses.replace(sample_real_episodes(1, 0)[0], scene_id="mesh_kitchen")
    with pytest.raises(NavmemError, match="episode r000: scene 'mesh_kitchen' cannot be loaded"):
        check_episodes_playable([episode], SMALL)
