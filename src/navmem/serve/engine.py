"""The served agent: built once from its spec as `navmem eval` builds it, one fresh agent per episode.

`navmem eval` builds each episode's agent with `navmem.agents.factory.build_agent(spec, sim, seed)`.
The server does the same through the factory, once, and then gives every episode an agent of its
own around the *same* loaded model: its own streaming memory (the hiermem window and slots, the
compressed-memory navigator's KV-cache memory and map), seeded with the seed the episode was
opened with. Loading a checkpoint per episode would give the same weights at a far higher price.
Without a checkpoint the tiny random policies are drawn from the seed, so those episodes get a
whole factory build each, exactly as the evaluation does.

Only agents that need nothing but what a robot has are served: hiermem, astra (vlm), random. The
oracle and the frontier baselines read the simulator's ground truth and are refused.

`act_batch` runs the steps of several episodes at once: hiermem agents sharing one policy put all
their frames through the vision tower in one call (`navmem.agents.hiermem.act_many`, each row
equal to its own call); other agents act one after another.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from navmem.agents.base import Agent, AgentSpec
from navmem.errors import NavmemError
from navmem.sim.base import Action, Observation, SimConfig

SERVABLE = ("hiermem", "astra", "vlm", "random")
# what each step must carry besides the frame, by canonical agent name
NEEDS: dict[str, tuple[str, ...]] = {"astra": ("depth", "pose"), "hiermem": (), "random": ()}


@dataclass
class StepResult:
    """What one step answers besides the action: the navigator's answer, target and counters."""

    action: Action
    answer: str | None = None
    target: list[float] | None = None
    stats: dict[str, int] | None = None


class AgentMaker:
    """Builds one episode agent after another for a spec (module doc)."""

    def __init__(self, spec: AgentSpec) -> None:
        """Check the spec and load its model once; NavmemError for an agent that cannot be served."""
        from navmem.agents.factory import build_agent, canonical_name, check_spec

        if spec.name not in SERVABLE:
            raise NavmemError(f"agent {spec.name!r} cannot be served (it reads the simulator's ground truth "
                              f"or is unknown); serve one of: {', '.join(SERVABLE)}")  # fmt: skip
        check_spec(spec)
        self.spec = spec
        self.name = canonical_name(spec.name)
        self.needs = NEEDS[self.name]
        if self.name == "astra":
            planner = str(spec.options.get("planner", "auto"))
            if planner == "follower":
                raise NavmemError("agent 'astra': --set planner=follower needs a simulator's navmesh; a served "
                                  "agent plans over its own map (planner=map or auto)")  # fmt: skip
        # with a checkpoint, the one loaded model every episode shares; without one, built per episode
        self._template: Any = build_agent(spec, None, 0) if spec.checkpoint is not None else None

    def make(self, seed: int, camera: SimConfig) -> Agent:
        """A fresh agent for one episode: its own memory, seeded with `seed`, seeing through `camera`."""
        from navmem.agents.factory import build_agent

        if self._template is None:
            agent = build_agent(self.spec, None, seed)
            return self._with_camera(agent, seed, camera) if self.name == "astra" else agent
        if self.name == "hiermem":
            from navmem.agents.hiermem import HierMemAgent

            template = self._template
            return HierMemAgent(template.policy, seed=seed, stop_threshold=template.stop_threshold,
                                sample=template.sample)  # fmt: skip
        return self._with_camera(self._template, seed, camera)

    @staticmethod
    def _with_camera(agent: Any, seed: int, camera: SimConfig) -> Agent:
        from navmem.agents.vlm import VLMAgent

        return VLMAgent(agent.navigator, agent.tokenizer, sim=None, config=agent.config, seed=seed, camera=camera)


def result_of(agent: Any, action: Action) -> StepResult:
    """The reply fields of one step of `agent`."""
    report = getattr(agent, "decision_stats", None)
    stats = {str(k): int(v) for k, v in report().items()} if callable(report) else None
    target = getattr(agent, "_target", None)
    answer = getattr(agent, "last_answer", None)
    point = None if target is None else [float(v) for v in target.point]
    return StepResult(action=Action.parse(action), answer=answer, target=point, stats=stats)


def act_batch(agents: Sequence[Any], observations: Sequence[Observation]) -> list[StepResult | NavmemError]:
    """One step of each (agent, observation) pair; an agent's NavmemError is its own result, not the batch's."""
    from navmem.agents.hiermem import HierMemAgent, act_many

    out: list[StepResult | NavmemError | None] = [None] * len(agents)
    grouped: dict[int, list[int]] = {}
    for i, agent in enumerate(agents):
        if isinstance(agent, HierMemAgent):
            grouped.setdefault(id(agent.policy), []).append(i)
        else:
            out[i] = _act_one(agent, observations[i])
    for indices in grouped.values():
        actions = act_many([agents[i] for i in indices], [observations[i] for i in indices])
        for i, action in zip(indices, actions):
            out[i] = action if isinstance(action, NavmemError) else result_of(agents[i], action)
    return out  # type: ignore[return-value]


def _act_one(agent: Any, obs: Observation) -> StepResult | NavmemError:
    try:
        return result_of(agent, agent.act(obs))
    except NavmemError as exc:
        return exc
