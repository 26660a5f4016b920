"""Closed-loop rollout of one episode: drive an agent in a simulator and record an EpisodeResult.

Multi-step (chained) episodes run sub-goal by sub-goal without a reset: the agent sees the active
sub-goal's instruction in `obs.instruction`, its index in `obs.subgoal` and every instruction of
the chain in `obs.info["chain"]`. Its STOP ends the active sub-goal (judged by geodesic distance,
as VLN-CE does) and the next one starts from where it stopped, on the same observation. The step
budget covers the whole episode; STOP counts as a step, as in Habitat. Sub-goals the budget never
reached are recorded as not attempted (failures).

Goals with several targets (an object goal's view points) are scored by the distance to the nearest.
Lifelong episodes (`tasks/lifelong.py`) say more about each sub-goal in `info["subtasks"]`: its
revisit flag goes into the sub-goal's result (for the first-visit / revisit split), and an image
goal's picture is rendered from its stored camera pose when the sub-goal begins and handed to the
agent in `obs.info["goal_image"]` for as long as it is active.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from navmem.agents.base import Agent, GoalSpec
from navmem.episode import Episode, subtask_info
from navmem.errors import NavmemError
from navmem.sim.base import Action, Observation, Simulator
from navmem.sim.goal_geometry import goal_distance, render_subtask_image
from navmem.tasks.metrics import EpisodeResult, SubgoalResult

Vec3 = tuple[float, float, float]


def _vec(p: Sequence[float]) -> Vec3:
    return (float(p[0]), float(p[1]), float(p[2]))


def _dist(a: Vec3, b: Vec3) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


def shortest_path_length(sim: Simulator, episode: Episode) -> float:
    """The `l` of SPL: the episode's stored geodesic distance (summed over segments for chains).

    Falls back to the stored per-goal distances, then to geodesic distances computed in the
    simulator (start → goal 1 → goal 2 ...), for episodes written without them.
    """
    if episode.geodesic_distance > 0.0:
        return float(episode.geodesic_distance)
    if all(g.geodesic_distance is not None for g in episode.goals):
        return float(sum(g.geodesic_distance for g in episode.goals))  # type: ignore[misc]
    total = 0.0
    here = _vec(episode.start_position)
    for goal in episode.goals:
        total += float(sim.geodesic_distance(here, goal.position))
        here = _vec(goal.position)
    return total


def _annotate(obs: Observation, episode: Episode, index: int, chain: list[str],
              image: np.ndarray | None = None) -> Observation:
    """Tell the agent which sub-goal is active (the simulator leaves these fields empty)."""
    goal = episode.goals[index]
    obs.instruction = goal.instruction or (episode.instruction if len(episode.goals) == 1 else "")
    obs.subgoal = index
    obs.info = {**obs.info, "chain": list(chain), "num_subgoals": len(chain)}
    if image is not None:
        obs.info["goal_image"] = image
    return obs


def _flag(value: Any) -> bool | None:
    return None if value is None else bool(value)


def run_episode(sim: Simulator, agent: Agent, episode: Episode, max_steps: int = 500,
                max_steps_per_subgoal: int | None = None) -> EpisodeResult:
    """Run `agent` on `episode` in `sim` until every sub-goal is stopped or `max_steps` is spent.

    With `max_steps_per_subgoal`, a sub-goal that has used that many steps ends there, unstopped (a
    failure), and the next one begins: one lost sub-task cannot spend the rest of a lifelong episode.
    """
    if max_steps < 1:
        raise NavmemError(f"max_steps must be at least 1, got {max_steps}")
    if max_steps_per_subgoal is not None and max_steps_per_subgoal < 1:
        raise NavmemError(f"max_steps_per_subgoal must be at least 1, got {max_steps_per_subgoal}")
    cap = max_steps_per_subgoal or max_steps
    if not episode.goals:
        raise NavmemError(f"episode {episode.episode_id!r} has no goals")
    obs = sim.reset(episode)
    agent.reset(GoalSpec.from_episode(episode))
    chain = [g.instruction or episode.instruction for g in episode.goals]

    position = _vec(obs.state.position)
    trajectory: list[Vec3] = [position]
    headings: list[float] = [float(obs.state.heading)]
    steps = 0
    collisions = 0
    subgoals: list[SubgoalResult] = []

    for index, goal in enumerate(episode.goals):
        distance = goal_distance(sim, position, goal)
        info = subtask_info(episode, index)
        revisit = _flag(info.get("revisit"))
        if steps >= max_steps:
            subgoals.append(
                SubgoalResult(index, float(goal.radius), position, distance, distance, False, 0.0, 0, attempted=False,
                              start_distance=distance, revisit=revisit)
            )
            continue
        image = render_subtask_image(sim, info)
        obs = _annotate(obs, episode, index, chain, image)
        start_distance = distance
        closest = distance
        sub_steps = 0
        sub_length = 0.0
        stopped = False
        while steps < max_steps and sub_steps < cap:
            raw = agent.act(obs)
            try:
                action = Action.parse(raw)
            except NavmemError as exc:
                raise NavmemError(f"episode {episode.episode_id!r}, step {steps}: agent returned {exc}") from None
            steps += 1
            sub_steps += 1
            if action == Action.STOP:
                stopped = True
                break
            obs = _annotate(sim.step(action), episode, index, chain, image)
            collisions += int(bool(obs.collided))
            new_position = _vec(obs.state.position)
            sub_length += _dist(position, new_position)
            position = new_position
            trajectory.append(position)
            headings.append(float(obs.state.heading))
            distance = goal_distance(sim, position, goal)
            closest = min(closest, distance)
        subgoals.append(
            SubgoalResult(index, float(goal.radius), position, distance, closest, stopped, sub_length, sub_steps,
                          start_distance=start_distance, revisit=revisit)
        )

    return EpisodeResult(
        episode_id=episode.episode_id,
        scene_id=episode.scene_id,
        subgoals=tuple(subgoals),
        trajectory=tuple(trajectory),
        headings=tuple(headings),
        collisions=collisions,
        steps=steps,
        shortest_path_length=shortest_path_length(sim, episode),
        agent_stats=_agent_stats(agent),
    )


def _agent_stats(agent: Agent) -> dict[str, int] | None:
    """The agent's `decision_stats()` (policy agents report their answers), or None (a remote agent's
    server may keep none)."""
    report = getattr(agent, "decision_stats", None)
    stats = report() if callable(report) else None
    return None if stats is None else {str(k): int(v) for k, v in stats.items()}
