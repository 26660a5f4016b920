"""The Agent protocol: what the evaluation harness drives."""

from __future__ import annotations

from typing import Protocol

from navmem.sim.base import Action, Observation
from navmem.tasks.episode import Episode


class Agent(Protocol):
    """A policy with its memory. `reset` starts an episode; `act` is called once per step.

    For multi-step episodes there is no reset between sub-goals: the harness changes
    `obs.subgoal` and `obs.instruction`, and the agent's STOP ends the current sub-goal.
    """

    def reset(self, episode: Episode) -> None:
        """Forget the previous episode and prepare for this one."""
        ...

    def act(self, obs: Observation) -> Action:
        """The next action for this observation."""
        ...
