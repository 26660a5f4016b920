"""ShortestPathFollower: reaches goals with near-geodesic paths, stops inside the radius, never wedges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navmem.scene.house import House
from navmem.sim.base import Action, AgentState, SimConfig
from navmem.sim.embedded import navigation_factory
from navmem.sim.follower import ShortestPathFollower
from navmem.sim.navgrid import NavGrid


def _sim_for(house: House):
    """A simulator without a renderer over `house`: the follower needs only the Simulator protocol."""
    sim = navigation_factory(SimConfig())()
    sim._load(house)  # noqa: SLF001 (a hand-built house has no seed to rebuild it from)
    return sim


@pytest.fixture(scope="module")
def sim(house: House):
    """The hand-built house in a simulator (its grid is the `grid` fixture's: same default settings)."""
    return _sim_for(house)


def _pairs(grid: NavGrid, rng: np.random.Generator, n: int, lo: float, hi: float) -> list[tuple[tuple, tuple, float]]:
    """n random (start, goal, geodesic) pairs on the largest island with lo < geodesic < hi."""
    out = []
    while len(out) < n:
        a = grid.sample_navigable(rng, grid.largest_island)
        b = grid.sample_navigable(rng, grid.largest_island)
        d = grid.geodesic_distance(a, b)
        if lo < d < hi:
            out.append((a, b, d))
    return out


def _run(follower: ShortestPathFollower, start: AgentState, goal: tuple, radius: float, cap: int):
    motion = follower.sim.motion
    actions, states = follower.rollout(start, goal, radius, cap)
    length = sum(math.dist(p.position, q.position) for p, q in zip(states, states[1:]))
    collisions = 0
    state = start
    for action in actions:  # replay through the motion model on its own to count collisions
        state, hit = motion.step(state, action)
        collisions += hit
    assert state == states[-1]
    return actions, states, length, collisions


def test_follower_reaches_tight_goals_on_near_geodesic_paths(sim) -> None:
    grid = sim.navgrid
    follower = ShortestPathFollower(sim)
    rng = np.random.default_rng(3)
    radius = 0.3
    for a, b, d in _pairs(grid, rng, 30, 2.0, 12.0):
        start = AgentState(a, float(rng.uniform(-math.pi, math.pi)))
        actions, states, length, collisions = _run(follower, start, b, radius, 400)
        end = grid.geodesic_distance(states[-1].position, b)
        assert actions[-1] == Action.STOP and end < radius
        # A 0.25 m step at headings quantised to 15 degrees: a few percent over the taut string.
        assert length <= 1.05 * (d - end) + 0.25, (a, b, d, length)
        assert collisions == 0


def test_move_to_oracle_spl(sim) -> None:
    """The move-to setting (3 m radius, goals 3-10 m away, 150-step cap): success 1 and SPL >= 0.98."""
    grid = sim.navgrid
    follower = ShortestPathFollower(sim)
    rng = np.random.default_rng(4)
    spl = []
    for a, b, d in _pairs(grid, rng, 40, 3.0, 10.0):
        actions, states, length, _ = _run(follower, AgentState(a, float(rng.uniform(-3, 3))), b, 3.0, 150)
        assert actions[-1] == Action.STOP and grid.geodesic_distance(states[-1].position, b) < 3.0
        spl.append(d / max(length, d))
    assert min(spl) >= 0.98


def test_chain_of_subgoals_without_reset(sim) -> None:
    grid = sim.navgrid
    follower = ShortestPathFollower(sim)
    goals = [(8.5, 0.0, 1.0), (1.0, 0.0, 7.0), (1.0, 0.0, 1.0)]
    state = AgentState((4.0, 0.0, 3.0), 0.0)
    total = 0.0
    for goal in goals:
        d = grid.geodesic_distance(state.position, goal)
        actions, states, length, _ = _run(follower, state, goal, 3.0, 150)
        assert actions[-1] == Action.STOP and grid.geodesic_distance(states[-1].position, goal) < 3.0
        assert length <= d
        total += length
        state = states[-1]
    assert total > 5.0


def test_stop_margin_and_first_action(sim) -> None:
    follower = ShortestPathFollower(sim, stop_margin=0.1)
    state = AgentState((1.0, 0.0, 1.0), 0.0)
    # 1.95 m away in a straight line: inside a 2 m radius but not by the margin, so keep going.
    assert follower.next_action(state, (1.0, 0.0, 2.95), 2.0) != Action.STOP
    assert follower.next_action(state, (1.0, 0.0, 2.85), 2.0) == Action.STOP
    # The goal straight behind (+z at heading 0): turn first, then keep turning the same way.
    first = follower.next_action(state, (1.0, 0.0, 3.5), 0.2)
    assert first in (Action.TURN_LEFT, Action.TURN_RIGHT)
    actions = follower.follow(state, (1.0, 0.0, 3.5), 0.2)
    turns = actions[: actions.index(Action.MOVE_FORWARD)]
    assert len(turns) == 12 and len(set(turns)) == 1
    assert actions[-1] == Action.STOP


def test_unreachable_goal_stops_at_once(sim) -> None:
    follower = ShortestPathFollower(sim)
    assert follower.follow(AgentState((1.0, 0.0, 1.0), 0.0), (11.0, 0.0, 1.0), 3.0) == [Action.STOP]


def test_object_goal_is_snapped(sim) -> None:
    """A goal at an object's centre (the table, not navigable) is approached like its snapped point."""
    grid = sim.navgrid
    follower = ShortestPathFollower(sim)
    actions, states, _, _ = _run(follower, AgentState((1.0, 0.0, 3.5), 0.0), (2.5, 0.0, 2.0), 0.5, 150)
    assert actions[-1] == Action.STOP and grid.geodesic_distance(states[-1].position, (2.5, 0.0, 2.0)) < 0.5


@pytest.fixture(scope="module")
def generated_house() -> House:
    generate = pytest.importorskip("navmem.scene.generate")
    return generate.generate_house(3)


def test_follower_on_generated_house(generated_house: House) -> None:
    sim = _sim_for(generated_house)
    grid = sim.navgrid
    follower = ShortestPathFollower(sim)
    rng = np.random.default_rng(8)
    for a, b, d in _pairs(grid, rng, 20, 3.0, 10.0):
        actions, states, length, _ = _run(follower, AgentState(a, 0.0), b, 0.5, 300)
        end = grid.geodesic_distance(states[-1].position, b)
        assert actions[-1] == Action.STOP and end < 0.5
        assert length <= 1.05 * (d - end) + 0.25


@pytest.mark.slow
def test_oracle_acceptance_on_generated_houses() -> None:
    """The evaluation's bar: 200 move-to episodes (3 m radius, 3-10 m) and 3-goal chains, SR 1, SPL >= 0.98."""
    generate = pytest.importorskip("navmem.scene.generate")
    rng = np.random.default_rng(0)
    spl, chain_spl = [], []
    for seed in range(20):
        sim = _sim_for(generate.generate_house(100 + seed))
        grid = sim.navgrid
        follower = ShortestPathFollower(sim)
        for a, b, d in _pairs(grid, rng, 10, 3.0, 10.0):
            actions, states, length, _ = _run(follower, AgentState(a, float(rng.uniform(-3, 3))), b, 3.0, 150)
            assert actions[-1] == Action.STOP and grid.geodesic_distance(states[-1].position, b) < 3.0
            spl.append(d / max(length, d))
        state = AgentState(grid.sample_navigable(rng, grid.largest_island), 0.0)
        best, walked = 0.0, 0.0
        for _ in range(3):
            while True:
                goal = grid.sample_navigable(rng, grid.largest_island)
                d = grid.geodesic_distance(state.position, goal)
                if 3.0 <= d <= 10.0:
                    break
            actions, states, length, _ = _run(follower, state, goal, 3.0, 150)
            assert actions[-1] == Action.STOP and grid.geodesic_distance(states[-1].position, goal) < 3.0
            best, walked, state = best + d, walked + length, states[-1]
        chain_spl.append(best / max(walked, best))
    assert len(spl) == 200 and float(np.mean(spl)) >= 0.98 and float(np.mean(chain_spl)) >= 0.98
