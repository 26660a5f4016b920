"""Build an agent by name: the one place that maps CLI names to agent classes.

Names map to small builder functions that import their module lazily, so asking for "random"
never imports torch. `build_agent(name, sim, seed)` is what the evaluation harness calls.
"""

from __future__ import annotations

from collections.abc import Callable

from navmem.agents.base import Agent
from navmem.errors import NavmemError
from navmem.sim.base import Simulator


def _random(sim: Simulator, seed: int) -> Agent:
    from navmem.agents.baselines import RandomAgent

    return RandomAgent(seed=seed)


def _oracle(sim: Simulator, seed: int) -> Agent:
    from navmem.agents.baselines import OracleAgent

    return OracleAgent(sim)


def _frontier(sim: Simulator, seed: int) -> Agent:
    from navmem.agents.baselines import FrontierAgent

    return FrontierAgent(sim, seed=seed)


def _vlm(sim: Simulator, seed: int) -> Agent:
    # The compressed-memory navigator; without a checkpoint, the tiny random one (closed-loop smoke runs).
    from navmem.agents.vlm import build_vlm_agent

    return build_vlm_agent(sim, seed=seed)


_BUILDERS: dict[str, Callable[[Simulator, int], Agent]] = {
    "random": _random,
    "oracle": _oracle,
    "frontier": _frontier,
    "vlm": _vlm,
}

AGENT_NAMES: tuple[str, ...] = tuple(_BUILDERS)


def build_agent(name: str, sim: Simulator, seed: int = 0) -> Agent:
    """The agent called `name` (one of AGENT_NAMES) acting in `sim`, seeded with `seed`."""
    builder = _BUILDERS.get(name)
    if builder is None:
        raise NavmemError(f"unknown agent {name!r}; choose one of: {', '.join(AGENT_NAMES)}")
    return builder(sim, int(seed))
