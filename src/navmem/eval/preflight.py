"""Check that every episode can be played before an evaluation writes anything.

A run that stops at episode 150 because its start lies off the map, or its goal on another
island, leaves a half-finished run directory behind. These checks need only the house and its
navigation grid (no renderer), so they cost a fraction of a second per house.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import groupby

from navmem.errors import NavmemError
from navmem.sim.base import SimConfig
from navmem.tasks.episode import Episode


def check_episodes_playable(episodes: Sequence[Episode], config: SimConfig) -> None:
    """NavmemError naming the first episode that was sampled on another house generator version,
    whose start is off the map, or whose goal is unreachable.

    Goals are checked in order from where the previous segment could end (the previous goal),
    as a chained episode is played; a goal counts as reachable if it lies on the start's island.
    """
    from navmem.scene.generate import generate_house
    from navmem.scene.house import seed_from_scene_id
    from navmem.sim.navgrid import NavGrid

    ordered = sorted(episodes, key=lambda e: e.scene_id)
    for scene_id, group in groupby(ordered, key=lambda e: e.scene_id):
        house = generate_house(seed_from_scene_id(scene_id))
        grid = NavGrid.from_house(house, cell=config.grid_cell, agent_radius=config.agent_radius)
        version = house.generator.get("version")
        for episode in group:
            _check_generator_version(episode, version)
            _check_episode(episode, grid)


def _check_generator_version(episode: Episode, version: object) -> None:
    """Episodes sampled on another generator version name houses that no longer exist."""
    sampled = episode.info.get("house_generator_version")
    if sampled is not None and sampled != version:
        raise NavmemError(
            f"episode {episode.episode_id}: sampled on house generator version {sampled}, but this navmem "
            f"builds version {version} of {episode.scene_id}; resample the episodes with `navmem episodes`"
        )


def _check_episode(episode: Episode, grid) -> None:  # noqa: ANN001 (NavGrid, imported lazily)
    start = tuple(float(v) for v in episode.start_position)
    if not grid.is_navigable(start):
        raise NavmemError(
            f"episode {episode.episode_id}: start position {start} is off the navigable map of {episode.scene_id}"
        )
    here = start
    for k, goal in enumerate(episode.goals):
        if not math.isfinite(grid.geodesic_distance(here, goal.position)):
            raise NavmemError(
                f"episode {episode.episode_id}: goal {k} at {tuple(goal.position)} is unreachable "
                f"from {'the start' if k == 0 else f'goal {k - 1}'} in {episode.scene_id}"
            )
        here = tuple(float(v) for v in goal.position)
