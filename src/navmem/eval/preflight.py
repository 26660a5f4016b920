"""Check that every episode can be played, and that its goals belong to its scene, before a run writes anything.

A run that stops at episode 150 because its start lies off the map, or its goal on another
island, leaves a half-finished run directory behind; a goal that names an object of another scene
would be scored against the wrong thing. The checks go through the `Simulator` protocol (the
default builds embedded simulators without a renderer, so they cost a fraction of a second per
scene): every number finite, every radius positive, a goal's object present in the scene with the
category the goal claims, the start navigable and every goal reachable in order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import groupby

from navmem.episode import Episode
from navmem.errors import NavmemError
from navmem.sim.base import SceneGraph, SimConfig, Simulator, SimulatorFactory


def check_episodes_playable(
    episodes: Sequence[Episode], config: SimConfig, sim_factory: SimulatorFactory | None = None
) -> None:
    """NavmemError naming the first episode that cannot be played or whose goals do not fit its scene.

    Goals are checked in order from where the previous segment could end (the previous goal),
    as a chained episode is played; a goal counts as reachable when its geodesic distance is finite.
    `sim_factory` defaults to a scene router without renderers (houses, floor plans, mesh files).
    """
    for episode in episodes:  # cheap checks first: nothing is loaded for a malformed file
        _check_numbers(episode)
    if sim_factory is None:
        import functools

        from navmem.sim.scenes import navigation_router

        sim_factory = functools.partial(navigation_router, config)
    sim = sim_factory()
    try:
        ordered = sorted(episodes, key=lambda e: e.scene_id)
        for scene_id, group in groupby(ordered, key=lambda e: e.scene_id):
            try:
                sim.load_scene(scene_id)
            except NavmemError as exc:
                first = next(iter(group))
                raise NavmemError(f"episode {first.episode_id}: scene {scene_id!r} cannot be loaded ({exc})") from None
            graph = sim.scene_graph()
            for episode in group:
                _check_generator_version(episode, graph.info.get("generator_version"))
                _check_goals_in_scene(episode, graph)
                _check_episode(episode, sim)
    finally:
        sim.close()


def _finite(values: Sequence[float]) -> bool:
    try:
        return all(math.isfinite(float(v)) for v in values)
    except (TypeError, ValueError):
        return False


def _check_numbers(episode: Episode) -> None:
    """Every coordinate finite, every radius a positive finite number."""
    eid = episode.episode_id
    if len(episode.start_position) != 3 or not _finite(episode.start_position):
        raise NavmemError(f"episode {eid}: start_position {tuple(episode.start_position)} must be 3 finite numbers")
    if not _finite(episode.start_rotation):
        raise NavmemError(f"episode {eid}: start_rotation {tuple(episode.start_rotation)} must be finite numbers")
    if not episode.goals:
        raise NavmemError(f"episode {eid}: no goals")
    _check_subtasks(episode)
    for k, goal in enumerate(episode.goals):
        if len(goal.position) != 3 or not _finite(goal.position):
            raise NavmemError(f"episode {eid}: goal {k} position {tuple(goal.position)} must be 3 finite numbers")
        if not _finite([goal.radius]) or float(goal.radius) <= 0.0:
            raise NavmemError(f"episode {eid}: goal {k} radius {goal.radius} must be a positive number of metres")


def _check_subtasks(episode: Episode) -> None:
    """Lifelong episodes: one sub-task record per goal; an image goal keeps the pose its image is rendered from."""
    subtasks = episode.info.get("subtasks")
    if subtasks is None:
        return
    eid = episode.episode_id
    if not isinstance(subtasks, list) or len(subtasks) != len(episode.goals):
        raise NavmemError(f"episode {eid}: info.subtasks must list one record per goal ({len(episode.goals)})")
    for k, sub in enumerate(subtasks):
        if not isinstance(sub, dict):
            raise NavmemError(f"episode {eid}: info.subtasks[{k}] must be an object")
        if sub.get("kind") == "description" and not (isinstance(sub.get("facts"), dict) and sub["facts"]):
            raise NavmemError(f"episode {eid}: sub-task {k} is a description goal without its checked claims "
                              f"(facts); resample with `navmem episodes`")
        if sub.get("kind") == "image":
            pose = sub.get("image_pose")
            if not (isinstance(pose, list) and len(pose) == 4 and _finite(pose)):
                raise NavmemError(f"episode {eid}: sub-task {k} is an image goal without its image "
                                  f"(image_pose must be [x, y, z, heading]); resample with `navmem episodes`")


def _check_goals_in_scene(episode: Episode, graph: SceneGraph) -> None:
    """A goal that names an object must name one of this scene's, with the category it claims."""
    for k, goal in enumerate(episode.goals):
        if goal.object_id is None:
            continue
        if not graph.has_object(int(goal.object_id)):
            raise NavmemError(f"episode {episode.episode_id}: goal {k} names object {goal.object_id}, "
                              f"which scene {graph.scene_id} does not have")
        actual = graph.object(int(goal.object_id)).category
        if goal.category is not None and goal.category != actual:
            raise NavmemError(f"episode {episode.episode_id}: goal {k} says object {goal.object_id} is a "
                              f"{goal.category!r}, but in scene {graph.scene_id} it is a {actual!r}")


def _check_generator_version(episode: Episode, version: object) -> None:
    """Episodes sampled on another generator version name houses that no longer exist."""
    sampled = episode.info.get("house_generator_version")
    if sampled is not None and version is not None and sampled != version:
        raise NavmemError(
            f"episode {episode.episode_id}: sampled on house generator version {sampled}, but this navmem "
            f"builds version {version} of {episode.scene_id}; resample the episodes with `navmem episodes`"
        )


def _check_episode(episode: Episode, sim: Simulator) -> None:
    start = tuple(float(v) for v in episode.start_position)
    if not sim.is_navigable(start):  # type: ignore[arg-type]
        raise NavmemError(
            f"episode {episode.episode_id}: start position {start} is off the navigable map of {episode.scene_id}"
        )
    here = start
    for k, goal in enumerate(episode.goals):
        if not math.isfinite(sim.geodesic_distance(here, tuple(goal.position))):  # type: ignore[arg-type]
            raise NavmemError(
                f"episode {episode.episode_id}: goal {k} at {tuple(goal.position)} is unreachable "
                f"from {'the start' if k == 0 else f'goal {k - 1}'} in {episode.scene_id}"
            )
        here = tuple(float(v) for v in goal.position)
