"""Hand-sampled episodes in a real generated house, for evaluation tests on the embedded simulator.

The episodes are drawn straight from the navigation grid (not the move-to sampler), so these
tests depend only on the simulator and the house generator.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navmem.episode import Episode, Goal

REAL_HOUSE_SEED = 9  # a small house: the simulator rebuilds it from the scene id


def sample_real_episodes(n_single: int, n_chain: int, seed: int = 0) -> list[Episode]:
    """Start/goal pairs 3-8 m apart (geodesic) on the largest island of a small generated house."""
    generate = pytest.importorskip("navmem.scene.generate")
    builders = pytest.importorskip("navmem.sim.grid_builders")
    house = generate.generate_house(REAL_HOUSE_SEED)  # as the simulator rebuilds it from the id
    grid = builders.grid_from_house(house)
    rng = np.random.default_rng(seed)
    island = grid.largest_island

    def next_goal(start: tuple[float, float, float]) -> tuple[tuple[float, float, float], float]:
        for _ in range(500):
            goal = grid.sample_navigable(rng, island=island)
            d = grid.geodesic_distance(start, goal)
            if 3.0 <= d <= 8.0:
                return goal, d
        raise RuntimeError("no goal 3-8 m away")

    episodes = []
    for i in range(n_single + n_chain):
        segments = 1 if i < n_single else 3
        start = grid.sample_navigable(rng, island=island)
        here, goals, total = start, [], 0.0
        for k in range(segments):
            goal, d = next_goal(here)
            goals.append(Goal(position=goal, radius=3.0, instruction=f"move to point {k}", geodesic_distance=d))
            here, total = goal, total + d
        h = float(rng.uniform(-math.pi, math.pi))
        episodes.append(
            Episode(
                episode_id=f"r{i:03d}",
                scene_id=house.scene_id,
                start_position=start,
                start_rotation=(0.0, math.sin(h / 2), 0.0, math.cos(h / 2)),
                goals=tuple(goals),
                instruction="; ".join(g.instruction for g in goals),
                reference_path=(start, *[g.position for g in goals]),
                geodesic_distance=total,
            )
        )
    return episodes
