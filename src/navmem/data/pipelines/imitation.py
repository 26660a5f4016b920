"""Imitation data for step-wise action policies: behaviour cloning from the shortest-path follower, DAgger.

The expert is `navmem.sim.follower.ShortestPathFollower`: from any state it names the action that
follows the goal's geodesic field, so it can label states the expert itself would never visit.

**Rollouts** (`dagger_rollout`). The agent starts at the episode's start in the simulator. At each
step t the follower labels the current state (`labels[t]`); with probability `beta` the executed
action is that label, else the policy's (`policy_act(obs)`, called at every step when beta < 1 so
a policy with memory sees every frame). The rollout ends when the executed action is STOP or after
`max_steps` steps. beta = 1 is pure behaviour cloning (the policy is never consulted); beta = 0
follows the policy, still labelling every visited state with the follower's action. DAgger's round
r uses beta = p ** r (`dagger_beta`; Ross et al. 2011 as VLN-CE schedules it, with p = 0 meaning 0).

**Samples.** One per step: the frames so far (oldest first, the current one last), the instruction,
the follower's label, the step index and the inflection flag (True at step 0 and wherever the label
differs from the previous label, as VLN-CE's `IWTrajectoryDataset` computes it). Inflection
weighting (Krantz et al. 2020, VLN-CE) gives inflection samples weight w and the others 1, and
normalises by the weights: an episode's loss is sum_t w_t l_t / sum_t w_t
(`navmem.policies.action_loss.weighted_action_loss`); `inflection_coefficient` gives VLN-CE's
choice of w, the inverse frequency of inflections.

The `bc` pipeline built on these rollouts is `navmem.data.pipelines.bc`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from navmem.data.pipelines.moveto import FOLLOWER_STEP_CAP
from navmem.episode import Episode
from navmem.errors import NavmemError
from navmem.sim.base import Action, AgentState, Observation
from navmem.sim.follower import ShortestPathFollower
from navmem.sim.semantic_labels import category_grid, instance_classes, target_view

PolicyAct = Callable[[Observation], "Action | int | str"]


class Expert(Protocol):
    """What labels a state: the follower's `next_action`."""

    def next_action(self, state: AgentState, goal: Sequence[float], radius: float) -> Action:
        """The expert's action from `state` towards `goal`."""
        ...


def make_expert(sim: Any) -> ShortestPathFollower:
    """A fresh shortest-path follower for the simulator's loaded scene and motion settings.

    Fresh per rollout: the follower remembers the heading it is turning to at a spot, so sharing
    one across rollouts would let one episode's decision leak into the next.
    """
    return ShortestPathFollower(sim)  # on the Simulator protocol: any backend


# ----------------------------------------------------------------------------- rollouts
@dataclass
class Rollout:
    """One rolled-out episode: per step the state, frame, label and executed action."""

    episode_id: str
    instruction: str
    beta: float
    states: list[AgentState] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)
    labels: list[Action] = field(default_factory=list)  # the follower's action from states[t]
    executed: list[Action] = field(default_factory=list)  # what the agent did at step t
    # where the goal object is in frame t, and what its cells show (navmem.sim.semantic_labels)
    target_fraction: list[float] = field(default_factory=list)  # of the frame's pixels
    target_x: list[float | None] = field(default_factory=list)  # mean column in [-1, 1]; None when unseen
    category_grids: list[np.ndarray] = field(default_factory=list)  # (GRID, GRID) semantic classes per frame
    final_state: AgentState | None = None
    final_distance: float = math.inf  # geodesic, from the final state to the goal
    radius: float = 0.0

    @property
    def stopped(self) -> bool:
        """Whether the rollout ended with an executed STOP (not the step cap)."""
        return bool(self.executed) and self.executed[-1] == Action.STOP

    @property
    def success(self) -> bool:
        """Stopped within the goal's radius (the move-to success criterion)."""
        return self.stopped and self.final_distance <= self.radius

    @property
    def inflections(self) -> np.ndarray:
        """Inflection flags of the labels (see `inflection_flags`)."""
        return inflection_flags(self.labels)


def check_trainable(episode: Episode) -> None:
    """NavmemError unless the episode is a single-goal move-to episode allowed in training data."""
    if len(episode.goals) != 1:
        raise NavmemError(
            f"episode {episode.episode_id}: {len(episode.goals)} goals; composed multi-step episodes are "
            "evaluation-only and never become training samples"
        )
    if episode.info.get("eval_only"):
        raise NavmemError(f"episode {episode.episode_id}: marked eval_only; it never becomes training samples")


def dagger_beta(p: float, round_index: int) -> float:
    """beta = p ** round (round 0 is pure behaviour cloning unless p = 0, which means beta = 0 throughout)."""
    if not 0.0 <= float(p) <= 1.0 or not math.isfinite(float(p)):
        raise NavmemError(f"DAgger p must lie in [0, 1], got {p!r}")
    if int(round_index) < 0:
        raise NavmemError(f"DAgger round must be >= 0, got {round_index!r}")
    return 0.0 if p == 0.0 else float(p) ** int(round_index)


def dagger_rollout(
    sim: Any,
    episode: Episode,
    policy_act: PolicyAct | None,
    beta: float,
    rng: np.random.Generator,
    max_steps: int = FOLLOWER_STEP_CAP,
    expert: Expert | None = None,
) -> Rollout:
    """Roll the episode out mixing expert and policy by `beta`; every visited state labelled (module doc).

    `policy_act(obs)` returns the policy's action for the observation (an agent's `act`, already
    `reset` for this episode); it may be None only when beta = 1. `rng` draws one uniform per
    step whatever beta is, so a rollout depends only on (episode, policy, beta, rng's seed).
    """
    check_trainable(episode)
    beta = float(beta)
    if not 0.0 <= beta <= 1.0:
        raise NavmemError(f"beta must lie in [0, 1], got {beta!r}")
    if policy_act is None and beta < 1.0:
        raise NavmemError(f"beta = {beta:g} < 1 mixes in the policy, but no policy was given")
    if int(max_steps) < 1:
        raise NavmemError(f"max_steps must be >= 1, got {max_steps!r}")
    goal = episode.goals[0]
    expert = expert if expert is not None else make_expert(sim)
    rollout = Rollout(episode.episode_id, episode.instruction, beta, radius=float(goal.radius))
    obs = sim.reset(episode)
    classes = instance_classes(sim)
    for _ in range(int(max_steps)):
        obs.instruction = episode.instruction
        label = Action.parse(expert.next_action(obs.state, goal.position, goal.radius))
        use_expert = bool(rng.random() < beta)
        chosen = Action.parse(policy_act(obs)) if policy_act is not None and beta < 1.0 else None
        action = label if use_expert or chosen is None else chosen
        rollout.states.append(obs.state)
        rollout.frames.append(np.array(obs.rgb, dtype=np.uint8, copy=True))
        rollout.labels.append(label)
        rollout.executed.append(action)
        fraction, column = target_view(obs.semantic, goal.object_id)
        rollout.target_fraction.append(fraction)
        rollout.target_x.append(column)
        rollout.category_grids.append(category_grid(obs.semantic, classes))
        if action == Action.STOP:
            break
        obs = sim.step(action)
    rollout.final_state = obs.state
    rollout.final_distance = float(sim.geodesic_distance(obs.state.position, goal.position))
    return rollout


def agent_policy(agent: Any) -> Callable[[Episode], PolicyAct]:
    """`make_policy` for `dagger_shard` from an Agent: reset it for each episode, then step its `act`."""
    from navmem.agents.base import GoalSpec

    def make(episode: Episode) -> PolicyAct:
        agent.reset(GoalSpec.from_episode(episode))
        return agent.act

    return make


def expert_rollout(sim: Any, episode: Episode, max_steps: int = FOLLOWER_STEP_CAP,
                   expert: Expert | None = None) -> Rollout:
    """Pure behaviour cloning: the follower drives (beta = 1)."""
    return dagger_rollout(sim, episode, None, 1.0, np.random.default_rng(0), max_steps, expert)


# ----------------------------------------------------------------------------- inflection weighting
def inflection_flags(labels: Sequence[int]) -> np.ndarray:
    """True at step 0 and wherever the label differs from the previous one (VLN-CE's definition)."""
    a = np.asarray([int(x) for x in labels], dtype=np.int64)
    flags = np.ones(a.shape, dtype=bool)
    if a.size > 1:
        flags[1:] = a[1:] != a[:-1]
    return flags


def inflection_weights(flags: Sequence[bool], weight: float) -> np.ndarray:
    """Per-sample weights: `weight` at inflections, 1 elsewhere (weight 1 switches weighting off)."""
    if not (math.isfinite(float(weight)) and float(weight) > 0.0):
        raise NavmemError(f"inflection weight must be a finite number > 0, got {weight!r}")
    return np.where(np.asarray(flags, dtype=bool), float(weight), 1.0)


def inflection_coefficient(flags: Sequence[bool]) -> float:
    """VLN-CE's inflection weight: the inverse frequency of inflections (steps / inflection steps)."""
    f = np.asarray(flags, dtype=bool)
    if f.size == 0 or not f.any():
        raise NavmemError("no inflection steps to compute an inflection coefficient from")
    return float(f.size / f.sum())
