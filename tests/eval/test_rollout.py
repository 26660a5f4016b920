"""run_episode on the open-plane double: sub-goal switching, budgets, success and errors."""

from __future__ import annotations

import math

import pytest
from eval_doubles import PlaneSim, ScriptAgent, WalkerAgent, make_episode

from navmem.episode import Episode
from navmem.errors import NavmemError
from navmem.eval.rollout import run_episode, shortest_path_length
from navmem.sim.base import Action, SimConfig
from navmem.tasks.metrics import navigation_error, path_length, spl, success


def test_straight_walk_success_and_spl():
    # Goal 8 m ahead (-z at heading 0), radius 3: 21 forward steps of 0.25 m reach 2.75 m, then STOP.
    sim = PlaneSim(SimConfig())
    ep = make_episode("e", [(0.0, -8.0)])
    r = run_episode(sim, ScriptAgent([Action.MOVE_FORWARD] * 21), ep)
    assert r.steps == 22 and len(r.trajectory) == 22
    assert r.subgoals[0].distance_to_goal == pytest.approx(8.0 - 21 * 0.25)
    assert success(r) and path_length(r) == pytest.approx(21 * 0.25)
    assert spl(r) == pytest.approx(8.0 / max(8.0, 5.25))  # = 1: walked less than l
    assert r.shortest_path_length == pytest.approx(8.0)


def test_stop_outside_radius_fails_but_oracle_counts_the_pass():
    # Walk through the goal 5 m ahead and on to 9 m: closest 0, stopped 4 m past it -> failure.
    sim = PlaneSim(SimConfig())
    ep = make_episode("e", [(0.0, -5.0)])
    r = run_episode(sim, ScriptAgent([Action.MOVE_FORWARD] * 36), ep)  # ends at z = -9: 4 m past
    assert not success(r) and r.subgoals[0].oracle_success
    assert r.subgoals[0].min_distance_to_goal == pytest.approx(0.0, abs=1e-9)
    assert navigation_error(r) == pytest.approx(4.0)


def test_budget_is_per_episode_and_no_stop_is_failure():
    sim = PlaneSim(SimConfig())
    ep = make_episode("e", [(0.0, -1.0), (0.0, -2.0), (0.0, -3.0)])
    r = run_episode(sim, ScriptAgent([Action.TURN_LEFT] * 100), ep, max_steps=7)
    assert r.steps == 7
    assert [s.attempted for s in r.subgoals] == [True, False, False]
    assert not any(s.success for s in r.subgoals) and not r.subgoals[0].stopped


def test_chain_runs_subgoals_without_reset_and_tells_the_agent():
    sim = PlaneSim(SimConfig())
    ep = make_episode("c", [(0.0, -6.0), (6.0, -6.0), (6.0, 2.0)])
    agent = WalkerAgent(seed=3, wobble=0.0)
    r = run_episode(sim, agent, ep, max_steps=500)
    assert sim.resets == [ep.scene_id]  # one reset for the whole chain
    assert success(r) and [s.success for s in r.subgoals] == [True, True, True]
    chain = tuple(g.instruction for g in ep.goals)
    indices = [s for s, _, _ in agent.seen]
    assert indices == sorted(indices) and set(indices) == {0, 1, 2}
    for k, instruction, seen_chain in agent.seen:
        assert instruction == ep.goals[k].instruction and seen_chain == chain
    # Each sub-goal starts where the previous one stopped, and lengths add up.
    assert sum(s.path_length for s in r.subgoals) == pytest.approx(path_length(r))
    assert sum(s.steps for s in r.subgoals) == r.steps
    for a, b in zip(r.subgoals, r.subgoals[1:]):
        assert math.dist(a.stop_position, ep.goals[a.index].position) <= 3.0
        assert b.steps >= 1


def test_collisions_are_counted():
    sim = PlaneSim(SimConfig())
    ep = make_episode("w", [(0.0, 15.0)], start=(0.0, -19.0))
    # Facing -z from z = -19: 4 forward steps reach the wall at -20, the next 6 are blocked.
    r = run_episode(sim, ScriptAgent([Action.MOVE_FORWARD] * 10), ep)
    assert r.collisions == 6


def test_unknown_action_is_a_navmem_error():
    sim = PlaneSim(SimConfig())
    ep = make_episode("bad", [(0.0, -8.0)])
    with pytest.raises(NavmemError, match=r"episode 'bad', step 1: agent returned unknown action 'jump'"):
        run_episode(sim, ScriptAgent([Action.MOVE_FORWARD, "jump"]), ep)
    with pytest.raises(NavmemError, match="max_steps"):
        run_episode(sim, ScriptAgent([]), ep, max_steps=0)


def test_shortest_path_length_fallbacks():
    sim = PlaneSim(SimConfig())
    ep = make_episode("e", [(3.0, 4.0), (3.0, 10.0)])
    assert shortest_path_length(sim, ep) == pytest.approx(11.0)
    bare = Episode.from_dict({**ep.to_dict(), "geodesic_distance": 0.0})
    assert shortest_path_length(sim, bare) == pytest.approx(11.0)  # recomputed in the simulator
