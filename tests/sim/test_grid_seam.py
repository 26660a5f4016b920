"""The simulator seam: move-to sampling, frontier data, preflight and closed-loop evaluation on a
simulator that implements only the protocols of `navmem.sim.base` (tests/sim/grid_sim.py)."""

from __future__ import annotations

import dataclasses
import functools
import inspect
import json
import math

import numpy as np
import pytest

from grid_scenes import FLOOR_Y
from grid_sim import GridSim, grid_sim_factory
from navmem.agents.baselines import OracleAgent
from navmem.agents.frontier import FrontierAgent
from navmem.data.pipelines.frontier import generate_shard
from navmem.data.pipelines.frontier_config import FrontierConfig
from navmem.data.pipelines.moveto import MoveToConfig, sample_moveto
from navmem.errors import NavmemError
from navmem.eval.preflight import check_episodes_playable
from navmem.eval.rollout import run_episode
from navmem.policies.coordinates import parse_coordinate
from navmem.sim import base
from navmem.sim.base import AgentState, SimConfig
from navmem.sim.follower import ShortestPathFollower
from navmem.tasks.metrics import success

SCENE = "grid_four_rooms"
SIZE = 48
CONFIG = SimConfig(width=SIZE, height=SIZE)
# The flat is small: goals 1.5-8 m away, success within 1 m.
MOVETO = MoveToConfig(size=SIZE, radius=1.0, min_distance=1.5, max_distance=8.0)


def _protocol_members() -> set[str]:
    names: set[str] = set()
    for proto in (base.Navigable, base.SceneSemantics, base.Simulator):
        names |= {n for n in vars(proto) if not n.startswith("_")}
    return names | set(base.Simulator.__annotations__)


def test_grid_sim_has_nothing_but_the_protocols() -> None:
    public = {n for n, _ in inspect.getmembers(GridSim) if not n.startswith("_")}
    public |= {n for n in vars(GridSim(CONFIG)) if not n.startswith("_")}
    assert public - {"render"} <= _protocol_members(), public - _protocol_members()
    missing = {n for n in _protocol_members() if not hasattr(GridSim(CONFIG), n)}
    assert not missing


@pytest.fixture(scope="module")
def moveto_episodes():
    factory = functools.partial(grid_sim_factory, CONFIG)
    return sample_moveto([SCENE], 4, 1, seed=3, config=MOVETO, sim_factory=factory).episodes


def test_moveto_sampling_on_the_grid_sim(moveto_episodes) -> None:
    assert len(moveto_episodes) >= 2
    sim = GridSim(CONFIG)
    sim.load_scene(SCENE)
    graph = sim.scene_graph()
    for e in moveto_episodes:
        assert e.scene_id == SCENE and e.start_position[1] == FLOOR_Y  # the floor's height, not 0
        goal = e.goals[0]
        assert graph.object(goal.object_id).category == goal.category and e.instruction == f"move to the {goal.category}"
        # The stored distance is the grid sim's own geodesic (its Dijkstra, not navmem's grid).
        # (the sampler measured goal -> start, this start -> goal: the same up to float noise)
        assert goal.geodesic_distance == pytest.approx(sim.geodesic_distance(e.start_position, goal.position), rel=1e-4)
        assert MOVETO.min_distance <= goal.geodesic_distance <= MOVETO.max_distance
        assert sim.geodesic_distance(e.reference_path[-1], goal.position) <= MOVETO.radius
        assert all(sim.is_navigable(p) for p in e.reference_path)


def test_preflight_on_the_grid_sim(moveto_episodes) -> None:
    factory = functools.partial(grid_sim_factory, CONFIG)
    check_episodes_playable(moveto_episodes, CONFIG, factory)  # all playable
    e = moveto_episodes[0]
    foreign = dataclasses.replace(e, goals=(dataclasses.replace(e.goals[0], object_id=999),))
    with pytest.raises(NavmemError, match=f"episode {e.episode_id}: goal 0 names object 999, which scene {SCENE}"):
        check_episodes_playable([foreign], CONFIG, factory)
    wrong = dataclasses.replace(e, goals=(dataclasses.replace(e.goals[0], category="piano"),))
    with pytest.raises(NavmemError, match="says object .* is a 'piano'"):
        check_episodes_playable([wrong], CONFIG, factory)


def test_follower_on_the_grid_sim_stops_inside_the_radius() -> None:
    sim = GridSim(CONFIG)
    sim.load_scene(SCENE)
    follower = ShortestPathFollower(sim)
    rng = np.random.default_rng(1)
    for _ in range(5):
        a, b = sim.sample_navigable(rng, 0), sim.sample_navigable(rng, 0)
        actions, states = follower.rollout(AgentState(a, 0.0), b, 0.5, 400)
        assert actions[-1] == 0 and sim.geodesic_distance(states[-1].position, b) < 0.5
        walked = sum(math.dist(p.position, q.position) for p, q in zip(states, states[1:]))
        assert walked <= 1.15 * sim.geodesic_distance(a, b) + 0.5


def test_oracle_and_frontier_agents_close_the_loop_on_the_grid_sim(moveto_episodes) -> None:
    sim = GridSim(CONFIG)
    oracle = [run_episode(sim, OracleAgent(sim), e, max_steps=300) for e in moveto_episodes]
    assert all(success(r) for r in oracle)
    assert all(r.trajectory[-1][1] == FLOOR_Y for r in oracle)
    frontier = [run_episode(sim, FrontierAgent(sim, seed=0), e, max_steps=300) for e in moveto_episodes]
    assert all(0 < r.steps <= 300 for r in frontier)
    # The frontier agent never reads the goal position, yet in a four-room flat it finds most goals.
    assert sum(success(r) for r in frontier) >= 1


def test_frontier_data_on_the_grid_sim() -> None:
    sim = GridSim(CONFIG)
    config = FrontierConfig(seed=2, episodes_per_house=2, size=SIZE, goal_kinds=("category", "description"),
                            min_distance=2.0, max_distance=10.0, max_steps=160)
    shard = generate_shard(SCENE, config, sim)
    assert shard.scene_id == SCENE and shard.episodes and shard.samples
    graph = sim.scene_graph()
    for row in shard.episodes:
        info = json.loads(row["info_json"])
        assert row["scene_id"] == SCENE and row["split"] in ("train", "val_unseen")
        assert all(graph.has_object(i) for i in info["goal"]["object_ids"])
    assert all(s["y"] == FLOOR_Y for s in shard.steps)
    for sample in shard.samples:
        parsed = parse_coordinate(sample["answer"])
        assert (parsed.x, parsed.y) == pytest.approx((sample["answer_x"], sample["answer_y"]), abs=0.01)
        # every sub-goal is a navigable point of the scene (map y is world z)
        assert sim.is_navigable((sample["answer_x"], FLOOR_Y, sample["answer_y"]))


@pytest.mark.parametrize("agent", ["oracle", "frontier"])
def test_evaluation_runs_on_the_grid_sim(tmp_path, moveto_episodes, agent: str) -> None:
    """The whole harness (preflight, rollouts, metrics, report with its maps) over the protocol-only simulator."""
    from navmem.episode import save_episodes
    from navmem.eval.backend import Backend, baseline_agent
    from navmem.eval.runner import EvalConfig, evaluate

    path = tmp_path / "episodes.json.gz"
    save_episodes(path, moveto_episodes)
    check = functools.partial(check_episodes_playable, sim_factory=functools.partial(GridSim, CONFIG))
    backend = Backend(grid_sim_factory, baseline_agent, ("oracle", "frontier"), check)
    metrics = evaluate(path, tmp_path / "run", EvalConfig(agent=agent, max_steps=300, sim=CONFIG), backend=backend,
                       report_samples=2)
    assert metrics is not None and metrics["num_episodes"] == len(moveto_episodes)
    if agent == "oracle":
        assert metrics["aggregate"]["success"]["mean"] == 1.0
    assert list((tmp_path / "run" / "report").glob("*_map.png"))  # the grid sim draws its own top-down map
