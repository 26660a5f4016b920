"""The Agent protocol, what an agent is told about its task (GoalSpec), and what eval runs (AgentSpec)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from navmem.sim.base import Action, Observation, Vec3

if TYPE_CHECKING:
    import numpy as np

    from navmem.episode import Episode, Goal


@dataclass(frozen=True)
class GoalSpec:
    """The task as an agent receives it, apart from any episode file (a server or a person can fill it).

    `goals` are the sub-goals in order; their positions are privileged (only the oracle and the
    ground-truth baselines read them). `episode_id` names this run of the task: agents seed from it.
    """

    episode_id: str
    instruction: str
    goals: tuple[Goal, ...]
    start_position: Vec3
    kind: str = "moveto"
    image_goal: np.ndarray | None = None

    @classmethod
    def from_episode(cls, episode: Episode) -> GoalSpec:
        """The goal specification of an episode record."""
        return cls(
            episode_id=episode.episode_id,
            instruction=episode.instruction,
            goals=tuple(episode.goals),
            start_position=tuple(float(v) for v in episode.start_position),  # type: ignore[arg-type]
            kind=str(episode.info.get("task", "moveto")),
        )


@dataclass(frozen=True)
class AgentSpec:
    """What an evaluation runs and `run.json` records: an agent name, its checkpoint and its options."""

    name: str
    checkpoint: str | None = None
    options: Mapping[str, str] = field(default_factory=dict)


class Agent(Protocol):
    """A policy with its memory. `reset` starts an episode; `act` is called once per step.

    For multi-step episodes there is no reset between sub-goals: the harness changes
    `obs.subgoal` and `obs.instruction`, and the agent's STOP ends the current sub-goal.
    """

    def reset(self, goal: GoalSpec) -> None:
        """Forget the previous episode and prepare for this task."""
        ...

    def act(self, obs: Observation) -> Action:
        """The next action for this observation."""
        ...
