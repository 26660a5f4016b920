"""Where the evaluation gets its simulator and agents from.

The runner never imports a simulator or agent module by name in its own code paths: it calls the
factories of a `Backend`. The default one builds the embedded simulator and the baseline agents;
tests pass a backend of small doubles. Factories must be module-level callables because workers
(spawned processes or Ray actors) receive the backend by pickling; the runner turns
`sim_factory` and the run's SimConfig into the `SimulatorFactory` each worker calls once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from navmem.agents.base import AgentSpec
from navmem.sim.base import SimConfig, Simulator


def embedded_simulator(config: SimConfig) -> Simulator:
    """The simulator of every scene kind an episode may name (`navmem.sim.scenes`): the embedded houses,
    and floor plans and mesh files, each loaded on the first episode that names it."""
    from navmem.sim.scenes import SceneRouter

    return SceneRouter(config)  # type: ignore[return-value]


def baseline_agent(spec: AgentSpec, sim: Any, seed: int) -> Any:
    """One of the agents of `navmem.agents.factory`, built from its spec (name, checkpoint, options)."""
    from navmem.agents.factory import build_agent

    return build_agent(spec, sim, seed)


def check_agent_spec(spec: AgentSpec) -> None:
    """`navmem.agents.factory.check_spec`: refuse a bad spec before the run writes anything."""
    from navmem.agents.factory import check_spec

    check_spec(spec)


@dataclass(frozen=True)
class Backend:
    """Factories for simulators and agents, and the agent names they accept."""

    # SimConfig -> a simulator with no scene loaded (functools.partial(sim_factory, config) is
    # the picklable SimulatorFactory of the run's workers).
    sim_factory: Callable[[SimConfig], Simulator]
    agent_factory: Callable[[AgentSpec, Any, int], Any]
    agent_names: tuple[str, ...]
    # Raises NavmemError for an episode that cannot be played (start off the map, goal unreachable).
    episode_check: Callable[[Any, SimConfig], None] | None = None
    # Raises NavmemError for a spec that cannot be built (missing checkpoint, unknown option).
    spec_check: Callable[[AgentSpec], None] | None = None


def default_backend() -> Backend:
    """The embedded simulator and the agents of `navmem.agents.factory.ACCEPTED_NAMES` (aliases included)."""
    from navmem.agents.factory import ACCEPTED_NAMES
    from navmem.eval.preflight import check_episodes_playable

    return Backend(embedded_simulator, baseline_agent, tuple(ACCEPTED_NAMES), check_episodes_playable, check_agent_spec)
