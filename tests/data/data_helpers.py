"""Helpers shared by the data-pipeline tests: Stage-1 start views, and reading a shard's step rows."""

from __future__ import annotations

from navmem.data.enrich import View
from navmem.data.moveto import MoveToConfig, sample_house
from navmem.scene.house import scene_id_for_seed
from navmem.sim.base import AgentState, SimConfig, quaternion_to_heading
from navmem.sim.embedded import EmbeddedSimulator


def start_views(house_seeds, per_house: int, seed: int, size: int) -> list[View]:
    """Single-segment move-to episodes of each house, as views of their first frames."""
    sim = EmbeddedSimulator(SimConfig(width=size, height=size))
    out = []
    try:
        for hs in house_seeds:
            episodes, _, _ = sample_house(sim, scene_id_for_seed(hs), per_house, 1, seed, MoveToConfig(size=size))
            for e in episodes:
                st = AgentState(e.start_position, quaternion_to_heading(e.start_rotation))
                obs = sim.set_state(st)
                out.append(View(e.episode_id, 0, e.instruction, int(e.goals[0].object_id), sim.scene_graph(), st,
                                obs.rgb.copy(), obs.semantic.copy()))
    finally:
        sim.close()
    return out


def episode_steps(shard, episode_id: str) -> list[dict]:
    """The episode's step rows in step order."""
    return sorted((s for s in shard.steps if s["episode_id"] == episode_id), key=lambda s: s["step_index"])


def step_pose(step: dict) -> AgentState:
    """The agent state a step row records."""
    return AgentState((step["x"], step["y"], step["z"]), step["heading"])
