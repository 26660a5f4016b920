"""Baseline agents behind the Agent protocol: random and oracle (shortest-path follower).

Both follow the multi-step convention of `agents/base.py`: no reset between sub-goals,
`obs.subgoal` names the current one and STOP ends it. The frontier agent, the classical modular
baseline, is `agents/frontier.py`; it shares `episode_rng` and `current_goal_index` from here.

* `RandomAgent`: uniform over MOVE_FORWARD / TURN_LEFT / TURN_RIGHT, STOP with probability `p_stop`
  (default 0.02, the share of STOP in VLN-CE's training actions that its random baseline samples).
  Its Generator is re-seeded on every `reset` from (seed, episode id), so an episode's actions do not
  depend on which episodes ran before it (the evaluation runs episodes on several workers).
* `OracleAgent`: the shortest-path follower (`sim/follower.py`, on the `Simulator` protocol) towards
  the true current sub-goal; the follower itself stops inside the radius. An upper bound, not a
  fair competitor.
"""
from __future__ import annotations

import zlib

import numpy as np

from navmem.agents.base import GoalSpec
from navmem.errors import NavmemError
from navmem.sim.base import Action, Observation, Simulator
from navmem.sim.follower import ShortestPathFollower

_MOVES = (Action.MOVE_FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT)


def episode_rng(seed: int, episode_id: str) -> np.random.Generator:
    """A Generator that depends only on (seed, episode id): stable across processes and run orders."""
    return np.random.default_rng([int(seed), zlib.crc32(episode_id.encode("utf-8"))])


def current_goal_index(episode: GoalSpec | None, obs: Observation) -> int:
    """The index of the sub-goal `obs` is on; NavmemError before a reset or for an index out of range."""
    if episode is None:
        raise NavmemError("agent.act called before agent.reset(episode)")
    if not 0 <= obs.subgoal < len(episode.goals):
        raise NavmemError(
            f"episode {episode.episode_id}: sub-goal index {obs.subgoal} out of range (it has {len(episode.goals)} goals)"
        )
    return obs.subgoal


class RandomAgent:
    """Uniformly random moves; STOP with a small probability per step."""

    def __init__(self, seed: int = 0, p_stop: float = 0.02) -> None:
        """`p_stop` is the chance of STOP at each step (the rest is split evenly over the three moves)."""
        if not 0.0 <= p_stop <= 1.0:
            raise NavmemError(f"p_stop must lie in [0, 1], got {p_stop}")
        self.seed = int(seed)
        self.p_stop = float(p_stop)
        self.rng = np.random.default_rng(self.seed)

    def reset(self, episode: GoalSpec) -> None:
        """Re-seed from (seed, episode id)."""
        self.rng = episode_rng(self.seed, episode.episode_id)

    def act(self, obs: Observation) -> Action:
        """One random action."""
        if self.rng.random() < self.p_stop:
            return Action.STOP
        return _MOVES[int(self.rng.integers(len(_MOVES)))]


class OracleAgent:
    """The shortest-path follower towards the true current sub-goal (uses privileged information)."""

    def __init__(self, sim: Simulator) -> None:
        """Follow on `sim`'s loaded scene (read at every step: the simulator may load another)."""
        self.sim = sim
        self.follower = ShortestPathFollower(sim)
        self.episode: GoalSpec | None = None

    def reset(self, episode: GoalSpec) -> None:
        """Remember the episode's goals."""
        self.episode = episode
        self._heading_for: tuple[int, tuple[float, float, float]] | None = None

    def act(self, obs: Observation) -> Action:
        """The follower's next action towards the sub-goal's nearest target; STOP inside the goal's radius.

        A goal with several targets (ObjectNav's view points of every instance) is walked to the one
        nearest by geodesic distance from where its sub-goal began, so the oracle's path is the
        shortest path the metrics measure SPL against.
        """
        index = current_goal_index(self.episode, obs)  # type: ignore[arg-type]
        goal = self.episode.goals[index]  # type: ignore[union-attr]
        if self._heading_for is None or self._heading_for[0] != index:
            targets = list(goal.targets)
            d = self.sim.geodesic_distances(targets, obs.state.position) if len(targets) > 1 else [0.0]
            self._heading_for = (index, tuple(float(v) for v in targets[int(np.argmin(d))]))  # type: ignore[assignment]
        return self.follower.next_action(obs.state, self._heading_for[1], goal.radius)
