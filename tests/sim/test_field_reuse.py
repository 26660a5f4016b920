"""Replanning only when the map changes near the path: a reused cost field gives the plan a fresh march gives.

The reference is independent of the reuse: `OccupancyMap.cost_field` always marches afresh, and
its nearest target and path are compared with what `plan` returns, waypoint and cost exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from navmem.sim.base import Action, SimConfig
from navmem.sim.occupancy import FREE, OCCUPIED, MapConfig, OccupancyMap

embedded = pytest.importorskip("navmem.sim.embedded")

from navmem.data.pipelines.moveto import MoveToConfig, sample_moveto  # noqa: E402

SIZE = 48


def _fresh_plan(omap: OccupancyMap, position, targets: np.ndarray, allow_unknown: bool, lookahead: float):
    field = omap.cost_field(position, allow_unknown=allow_unknown)
    target = None if field is None else field.nearest(targets)
    return None if target is None else field.plan_to(target, lookahead)


def _walk(episode, actions):
    """Depth and state after every action of `actions` from the episode's start (turns, steps, bumps)."""
    sim = embedded.EmbeddedSimulator(SimConfig(width=SIZE, height=SIZE))
    try:
        obs = sim.reset(episode)
        seen = [(obs.depth, obs.state)]
        for action in actions:
            obs = sim.step(action)
            seen.append((obs.depth, obs.state))
        return seen
    finally:
        sim.close()


@pytest.mark.parametrize("episode_index", [0, 1])
def test_plans_with_a_kept_field_equal_fresh_plans_along_a_walk(episode_index: int) -> None:
    episode = sample_moveto([14], 2, 1, seed=5, config=MoveToConfig(size=SIZE)).episodes[episode_index]
    pattern = [Action.TURN_LEFT] * 5 + [Action.MOVE_FORWARD] * 3 + [Action.TURN_RIGHT] * 2 + [Action.MOVE_FORWARD] * 4
    seen = _walk(episode, pattern * 3)
    omap = OccupancyMap(episode.start_position, SimConfig(width=SIZE, height=SIZE), MapConfig())
    goal = np.array([[episode.goals[0].position[0], episode.goals[0].position[2]]])
    compared = 0
    for depth, state in seen:
        omap.integrate(depth, state)
        for allow_unknown, targets in ((True, omap.disc_targets(goal, 0.5)), (False, omap.frontiers())):
            for _ in range(2):  # the second plan of a step meets an unchanged map
                got = omap.plan(state.position, targets, allow_unknown=allow_unknown, lookahead=0.6)
                want = _fresh_plan(omap, state.position, targets, allow_unknown, 0.6)
                assert got == want
                compared += 1
    assert omap.reused_fields >= compared // 2  # most plans came from a kept field: the check is not vacuous


def _room() -> tuple[OccupancyMap, tuple[float, float, float]]:
    """A 6 m x 6 m free room on a 0.1 m grid, the agent at its centre."""
    omap = OccupancyMap((0.0, 0.0, 0.0), SimConfig(width=SIZE, height=SIZE), MapConfig(cell=0.1, extent=12.0))
    omap.grid[30:90, 30:90] = FREE
    omap.invalidate()
    return omap, (0.05, 0.0, 0.05)


def test_a_change_far_from_the_path_keeps_the_field_one_on_it_marches_again() -> None:
    omap, start = _room()
    targets = omap.disc_targets(np.array([[2.0, 0.05]]), 0.3)  # 2 m along +x
    first = omap.plan(start, targets, allow_unknown=False)
    assert first is not None and omap.reused_fields == 0
    omap.grid[85, 35] = OCCUPIED  # a far corner, behind the agent
    omap.invalidate()
    assert omap.plan(start, targets, allow_unknown=False) == first == _fresh_plan(omap, start, targets, False, 0.6)
    assert omap.reused_fields == 1
    omap.grid[55:66, 64] = OCCUPIED  # a wall across the straight path
    omap.invalidate()
    blocked = omap.plan(start, targets, allow_unknown=False)
    assert omap.reused_fields == 1  # marched again
    assert blocked == _fresh_plan(omap, start, targets, False, 0.6)
    assert blocked is not None and blocked.cost > first.cost


def test_a_field_is_never_reused_from_another_cell_or_with_reuse_off() -> None:
    omap, start = _room()
    targets = omap.disc_targets(np.array([[2.0, 0.05]]), 0.3)
    omap.plan(start, targets)
    moved = (start[0] + 0.25, 0.0, start[2])
    assert omap.plan(moved, targets) == _fresh_plan(omap, moved, targets, False, 0.6)
    assert omap.reused_fields == 0
    omap.reuse_fields = False
    omap.plan(moved, targets)
    assert omap.reused_fields == 0
