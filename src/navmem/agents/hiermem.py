"""The hierarchical-memory agent: Move-to-Anything's policy acting step by step through its streaming state.

Every step the agent feeds `obs.rgb` to a `HierMemState` (one vision-tower call; the short-term
window slides, the long-term slots update from cached features, the instruction's prefix stays
cached) and returns the argmax of the four action logits — deterministic, nothing generated or parsed.
With `stop_threshold` T the agent stops as soon as P(stop) >= T and otherwise takes the likeliest move:
STOP is the rarest label (about 8 % of the follower's), so a policy that ranks the goal's states
above the rest can still leave P(stop) below the argmax's bar everywhere and never stop. T is
calibrated on held-out samples of houses outside the evaluation's, never on its episodes
(`navmem calibrate stop`, which the hiermem-cpu recipe runs after training): the result,
RUN/calibration_stop.json beside RUN/checkpoints/, names the step it was calibrated on, and an
evaluation of that step uses it where the command sets no ``stop_threshold`` (`run_decision`).
With `sample` the agent draws its action from the policy's probabilities (the moves alone under a
threshold) instead of taking the likeliest: an argmax policy that walks into a wall it cannot see sees
the same frame again, makes the same choice, and stays there; a draw leaves. The recipe records it in
the same file (``"sample": true``), so a plain evaluation of its step decides as the recipe's did.
Multi-step episodes keep the memory across sub-goals: a new sub-goal's instruction (its own, or the
episode's when it has none) only rebuilds the prefix cache.

`build_hiermem_agent(sim, seed, checkpoint, options)` loads any checkpoint
`navmem.policies.loading.load_policy` takes (a hiermem run, one of its step checkpoints, a saved
policy directory), or builds the tiny random policy without one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from navmem.agents.base import Agent, GoalSpec
from navmem.config import parse_settings
from navmem.errors import NavmemError
from navmem.sim.base import Action, Observation

# option -> type, read by `navmem.config` (the one settings parser); the last three only for the tiny policy
OPTION_TYPES: dict[str, type] = {"device": str, "stop_threshold": float, "sample": bool, "window": int,
                                 "long_term": int, "image_size": int}
OPTIONS = tuple(OPTION_TYPES)
CALIBRATION_FILE = "calibration_stop.json"  # RUN/<this>: `navmem calibrate stop`'s result for one of RUN's steps


class HierMemAgent:
    """A `HierMemPolicy` behind the Agent protocol (see module doc)."""

    def __init__(self, policy: Any, seed: int = 0, stop_threshold: float | None = None, sample: bool = False) -> None:
        """`policy` in eval mode; `stop_threshold`: stop when P(stop) reaches it (module doc), None for the plain
        argmax; `sample`: draw the action from the policy's probabilities instead of taking the likeliest
        (with `seed` and the episode id, so a run is the same bytes on any number of workers)."""
        from navmem.policies.hiermem.streaming import HierMemState

        if stop_threshold is not None:
            _check_stop_threshold(stop_threshold)
        self.policy = policy.eval()
        self.seed = int(seed)
        self.stop_threshold = stop_threshold
        self.sample = bool(sample)
        self._rng = torch_generator(self.seed, "")
        self.state = HierMemState(self.policy)
        self.goal: GoalSpec | None = None
        self._subgoal = -1
        self.last_logits: Any = None
        # cumulative over episodes, as the other agents' stats are
        self.stats: dict[str, int] = {"steps": 0, "episodes": 0, "instruction_changes": 0}

    def reset(self, goal: GoalSpec) -> None:
        """New episode: empty memory, the first sub-goal's instruction in the cached prefix."""
        if not goal.goals:
            raise NavmemError(f"episode {goal.episode_id}: no goals")
        self.goal = goal
        self._rng = torch_generator(self.seed, goal.episode_id)
        self._subgoal = 0
        self.state.reset(self._instruction(0, ""))
        self.stats["episodes"] += 1

    def act(self, obs: Observation) -> Action:
        """Remember the view, then the most likely of the four actions."""
        self._begin(obs)
        self.state.push(obs.rgb)
        return self._finish()

    def _begin(self, obs: Observation) -> None:
        """Check the step and follow a change of sub-goal (its instruction into the cached prefix)."""
        if self.goal is None:
            raise NavmemError("agent.act called before agent.reset(goal)")
        index = int(obs.subgoal)
        if not 0 <= index < len(self.goal.goals):
            count = len(self.goal.goals)
            raise NavmemError(f"episode {self.goal.episode_id}: sub-goal {index} out of range ({count} goals)")
        if index != self._subgoal:
            self._subgoal = index
            before = self.state.stats.prefix_builds
            self.state.set_instruction(self._instruction(index, obs.instruction))
            self.stats["instruction_changes"] += int(self.state.stats.prefix_builds != before)

    def _finish(self, logits: Any = None) -> Action:
        """The action for the frames pushed so far (`logits`: already computed for them, by `logits_many`)."""
        logits = self.state.action_logits() if logits is None else logits
        self.last_logits = logits
        self.stats["steps"] += 1
        return self._choose(logits)

    def _choose(self, logits: Any) -> Action:
        """The argmax, or with a stop threshold: STOP when P(stop) reaches it, else the likeliest move;
        with `sample`, a draw from the same probabilities (over the moves alone under a threshold)."""
        probs = logits.float().softmax(-1)
        first = 0
        if self.stop_threshold is not None:
            if float(probs[Action.STOP]) >= self.stop_threshold:
                return Action.STOP
            first = Action.STOP + 1  # the moves follow STOP
        probs = probs[first:]
        if self.sample:
            import torch

            return Action(int(torch.multinomial(probs, 1, generator=self._rng)) + first)
        return Action(int(probs.argmax()) + first)

    def _instruction(self, index: int, fallback: str) -> str:
        assert self.goal is not None
        return self.goal.goals[index].instruction or fallback or self.goal.instruction


def act_many(agents: list[HierMemAgent], observations: list[Observation]) -> list[Action | NavmemError]:
    """`agent.act(obs)` for each pair, with one vision-tower call for all the frames (`push_many`) and one
    language-model call for each set of equal shapes (`logits_many`); the
    agents share one policy (the episodes open on a server). Each action equals its own `act`'s; a
    step its agent refuses (a sub-goal out of range) is that NavmemError, and the others still act."""
    from navmem.policies.hiermem.streaming import logits_many, push_many

    out: list[Action | NavmemError] = []
    ready: list[int] = []
    for i, (agent, obs) in enumerate(zip(agents, observations, strict=True)):
        try:
            agent._begin(obs)
            ready.append(i)
            out.append(Action.STOP)  # replaced below
        except NavmemError as exc:
            out.append(exc)
    push_many([agents[i].state for i in ready], [observations[i].rgb for i in ready])
    for i, logits in zip(ready, logits_many([agents[i].state for i in ready])):
        out[i] = agents[i]._finish(logits)
    return out


def build_hiermem_agent(sim: Any, seed: int = 0, checkpoint: str | None = None,
                        options: Mapping[str, str] | None = None) -> Agent:  # fmt: skip
    """The agent from a hiermem checkpoint directory, or the tiny random policy (seeded) without one.

    `options` (strings, as the CLI passes them): `device` ("cpu", "cuda", ...), `stop_threshold` (module
    doc); for the tiny policy also `window`, `long_term` and `image_size`. `sim` is not needed: the
    policy sees only frames.
    """
    opts = parse_settings(OPTION_TYPES, options or {}, where="agent 'hiermem': ")
    device = opts.pop("device", "cpu")
    stop_threshold = opts.pop("stop_threshold", None)
    sample = bool(opts.pop("sample", False))
    if stop_threshold is not None:
        _check_stop_threshold(stop_threshold)  # before any loading
    if checkpoint is not None:
        if opts:
            raise NavmemError(f"agent 'hiermem': --set {sorted(opts)[0]}: applies only without a checkpoint")
        from navmem.policies.loading import load_policy

        # a run, one of its checkpoints (RUN/checkpoints/<step>), or a saved policy directory
        policy = load_policy(checkpoint, policy="hiermem", device=device)
    else:
        from navmem.policies.hiermem.configuration import HierMemConfig
        from navmem.policies.hiermem.tiny import tiny_policy

        ints = {"window": 4, "long_term": 8, "image_size": 32, **opts}
        config = HierMemConfig(window=ints["window"], long_term=ints["long_term"], frame_size=ints["image_size"])
        policy = tiny_policy(config, seed=int(seed), image_size=ints["image_size"]).to(device)
    return HierMemAgent(policy, seed=seed, stop_threshold=stop_threshold, sample=sample)


def torch_generator(seed: int, episode_id: str) -> Any:
    """A CPU torch Generator that depends only on (seed, episode id): stable across processes and run orders."""
    import zlib

    import torch

    # one 32-bit value: torch's CPU generator (mt19937) keeps only a seed's low 32 bits
    return torch.Generator().manual_seed(zlib.crc32(f"{int(seed)}:{episode_id}".encode("utf-8")))


def run_decision(checkpoint: str | Path) -> tuple[dict[str, str], Path] | None:
    """The decision rule a run recorded for this very step (RUN/calibration_stop.json): the agent options
    ``stop_threshold`` and, when the file says so, ``sample``, and the file; None for a checkpoint outside a
    run, a run without the file, or a file calibrated on another step. A file that exists but cannot be
    read is refused by name."""
    from navmem.jsonfile import read_json
    from navmem.policies.loading import CHECKPOINTS_DIR, step_dir

    step = step_dir(checkpoint)  # the loader verifies the files; here only the path matters
    if step is None or step.parent.name != CHECKPOINTS_DIR:
        return None  # a bare saved policy: no run around it
    path = step.parent.parent / CALIBRATION_FILE
    if not path.is_file():
        return None
    record = read_json(path)
    if not isinstance(record, dict):
        raise NavmemError(f"{path}: expected a JSON object")
    value = record.get("stop_threshold")
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not 0.0 < float(value) <= 1.0:
        raise NavmemError(f"{path}: stop_threshold must be a number in (0, 1], got {value!r}")
    sample = record.get("sample", False)
    if not isinstance(sample, bool):
        raise NavmemError(f"{path}: sample must be true or false, got {sample!r}")
    calibrated = Path(str(record.get("checkpoint", "")))
    # the step it was calibrated on: a later step of the same run has other weights, and so another P(stop)
    if not calibrated.is_dir() or calibrated.resolve() != step.resolve():
        return None
    options = {"stop_threshold": repr(float(value))}
    if sample:
        options["sample"] = "true"
    return options, path


def _check_stop_threshold(value: float) -> float:
    if not (math.isfinite(value) and 0.0 < value <= 1.0):
        raise NavmemError(f"hiermem agent: stop_threshold must lie in (0, 1], got {value}")
    return value
