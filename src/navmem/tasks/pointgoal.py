"""Geodesic point-goal episodes: a start and a goal point on one navigable island, no objects, no renderer.

What a real floor plan can host before any of its objects are known (habitat's PointNav shape):
start and goal drawn uniformly on the largest island, kept when the geodesic distance lies in
[min_distance, max_distance] and exceeds the straight-line distance by `min_ratio` (habitat's
PointNav sampler rejects most near-straight pairs the same way, so a task is not a straight walk);
the reference path is the simulator's shortest path. Deterministic in `seed`.
"""

from __future__ import annotations

import math

import numpy as np

from navmem.episode import Episode, Goal
from navmem.errors import NavmemError
from navmem.sim.base import heading_to_quaternion
from navmem.sim.scenes import scene_name

POINT_GOAL_RADIUS = 1.0  # metres; the success radius this project's object and lifelong tasks use
MAX_ATTEMPTS_PER_EPISODE = 200


def sample_pointgoal(sim, count: int, seed: int, min_distance: float = 1.0, max_distance: float = 30.0,
                     radius: float = POINT_GOAL_RADIUS, min_ratio: float = 1.0) -> list[Episode]:
    """`count` point-goal episodes on `sim`'s loaded scene (module doc); NavmemError when they cannot be found."""
    if count < 1 or not 0 < min_distance <= max_distance or not radius > 0:
        raise NavmemError(f"point goals: need count >= 1, 0 < min_distance <= max_distance and radius > 0 "
                          f"(got {count}, {min_distance}, {max_distance}, {radius})")
    rng = np.random.default_rng([int(seed), 7])
    scene = getattr(sim, "scene_id", None) or sim.scene_graph().scene_id
    episodes: list[Episode] = []
    attempts = 0
    while len(episodes) < count:
        attempts += 1
        if attempts > MAX_ATTEMPTS_PER_EPISODE * count:
            raise NavmemError(f"{scene}: found only {len(episodes)} of {count} point goals {min_distance:g}-"
                              f"{max_distance:g} m apart in {attempts - 1} draws")
        start, goal = sim.sample_navigable(rng, island=0), sim.sample_navigable(rng, island=0)
        d = float(sim.geodesic_distance(start, goal))
        straight = math.dist(start, goal)
        if not (math.isfinite(d) and min_distance <= d <= max_distance and d >= min_ratio * straight):
            continue
        heading = float(rng.uniform(-math.pi, math.pi))
        episodes.append(Episode(
            episode_id=f"{scene_name(scene)}_pg_{len(episodes):04d}", scene_id=scene, start_position=start,
            start_rotation=heading_to_quaternion(heading),
            goals=(Goal(position=goal, radius=float(radius), instruction="go to the goal point", geodesic_distance=d),),
            instruction="go to the goal point", reference_path=tuple(sim.shortest_path(start, goal)),
            geodesic_distance=d, info={"task": "pointgoal"},
        ))
    return episodes
