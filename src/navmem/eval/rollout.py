"""Closed-loop rollout of one episode: drive an agent in a simulator and record an EpisodeResult.

Multi-step (chained) episodes run sub-goal by sub-goal without a reset: the agent sees the active
sub-goal's instruction in `obs.instruction`, its index in `obs.subgoal` and every instruction of
the chain in `obs.info["chain"]`. Its STOP ends the active sub-goal (judged by geodesic distance,
as VLN-CE does) and the next one starts from where it stopped, on the same observation. The step
budget covers the whole episode; STOP counts as a step, as in Habitat. Sub-goals the budget never
reached are recorded as not attempted (failures).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from navmem.agents.base import Agent, GoalSpec
from navmem.errors import NavmemError
from navmem.sim.base import Action, Observation, Simulator
from navmem.tasks.episode import Episode, Goal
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


def goal_distance(sim: Simulator, position: Vec3, goal: Goal) -> float:
    """Geodesic distance from `position` to the nearest of the goal's targets (its view points, or its position)."""
    return min(float(sim.geodesic_distance(position, _vec(t))) for t in goal.targets)


def _annotate(obs: Observation, episode: Episode, index: int, chain: list[str]) -> Observation:
    """Tell the agent which sub-goal is active (the simulator leaves these fields empty)."""
    goal = episode.goals[index]
    obs.instruction = goal.instruction or (episode.instruction if len(episode.goals) == 1 else "")
    obs.subgoal = index
    obs.info = {**obs.info, "chain": list(chain), "num_subgoals": len(chain)}
    return obs


def run_episode(sim: Simulator, agent: Agent, episode: Episode, max_steps: int = 500) -> EpisodeResult:
    """Run `agent` on `episode` in `sim` until every sub-goal is stopped or `max_steps` is spent."""
    if max_steps < 1:
        raise NavmemError(f"max_steps must be at least 1, got {max_steps}")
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
        if steps >= max_steps:
            subgoals.append(
                SubgoalResult(index, float(goal.radius), position, distance, distance, False, 0.0, 0, attempted=False)
            )
            continue
        obs = _annotate(obs, episode, index, chain)
        closest = distance
        sub_steps = 0
        sub_length = 0.0
        stopped = False
        while steps < max_steps:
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
            obs = _annotate(sim.step(action), episode, index, chain)
            collisions += int(bool(obs.collided))
            new_position = _vec(obs.state.position)
            sub_length += _dist(position, new_position)
            position = new_position
            trajectory.append(position)
            headings.append(float(obs.state.heading))
            distance = goal_distance(sim, position, goal)
            closest = min(closest, distance)
        subgoals.append(
            SubgoalResult(index, float(goal.radius), position, distance, closest, stopped, sub_length, sub_steps)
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
    )
