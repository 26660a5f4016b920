"""The simulator: protocol and types, navigation grid, follower, renderers, the embedded simulator."""

from navmem.sim.base import Action, AgentState, Observation, SimConfig, Simulator

__all__ = ["Action", "AgentState", "Observation", "SimConfig", "Simulator"]
