"""The simulator: protocols and types, navigation grid, follower, renderers, the embedded simulator."""

from navmem.sim.base import (
    Action,
    AgentState,
    Island,
    Navigable,
    Observation,
    SceneGraph,
    SceneSemantics,
    SimConfig,
    Simulator,
    SimulatorFactory,
)

__all__ = [
    "Action", "AgentState", "Island", "Navigable", "Observation", "SceneGraph", "SceneSemantics", "SimConfig",
    "Simulator", "SimulatorFactory",
]
