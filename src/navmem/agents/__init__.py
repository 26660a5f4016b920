"""Agents: the protocol, baselines (random, oracle, frontier) and memory-model agents."""

from navmem.agents.base import Agent

__all__ = ["Agent"]
