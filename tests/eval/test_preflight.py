"""Unplayable episodes (start off the map, goal unreachable) are refused before a run writes anything."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from navmem.errors import NavmemError
from navmem.eval.runner import EvalConfig, evaluate
from navmem.scene.generate import generate_house
from navmem.sim.base import SimConfig
from navmem.sim.navgrid import NavGrid
from navmem.tasks.episode import save_episodes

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
    grid = NavGrid.from_house(generate_house(REAL_HOUSE_SEED))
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
