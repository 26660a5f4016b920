"""Where an episode's goals are, as a simulator sees them: distances to targets, image goals' pictures.

The rollout (`navmem.eval.rollout`) and the gymnasium environment (`navmem.sim.env`) judge a
sub-goal the same way: by the geodesic distance to the nearest of its targets, and they show an
image goal the picture rendered from its stored camera pose when the sub-goal begins.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from navmem.episode import Episode, Goal, subtask_info
from navmem.sim.base import AgentState, Simulator

Vec3 = tuple[float, float, float]


def _vec(p: Sequence[float]) -> Vec3:
    return (float(p[0]), float(p[1]), float(p[2]))


def goal_distance(sim: Simulator, position: Vec3, goal: Goal) -> float:
    """Geodesic distance from `position` to the nearest of the goal's targets (its view points, or its position)."""
    targets = goal.targets
    if len(targets) == 1:
        return float(sim.geodesic_distance(position, _vec(targets[0])))
    return float(sim.geodesic_distance(position, [_vec(t) for t in targets]))  # one field for all of them


def goal_image(sim: Simulator, episode: Episode, index: int) -> np.ndarray | None:
    """The goal image of an image sub-goal, rendered from its stored camera pose (GOAT-Bench does the same).

    The agent is put back where it stood, so rendering it changes nothing about the episode.
    """
    return render_subtask_image(sim, subtask_info(episode, index))


def render_subtask_image(sim: Simulator, info: dict[str, Any]) -> np.ndarray | None:
    """The picture at a sub-goal's stored `image_pose` (its `subtask_info`), or None without one."""
    pose = info.get("image_pose")
    if pose is None:
        return None
    here = sim.state()
    image = sim.set_state(AgentState((float(pose[0]), float(pose[1]), float(pose[2])), float(pose[3]))).rgb.copy()
    sim.set_state(here)
    return image
