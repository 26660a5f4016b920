"""The habitat-sim backend against a stand-in with habitat-sim's API surface (and against the real one where installed)."""

from __future__ import annotations

import math
from pathlib import Path

import habitat_standin
import numpy as np
import pytest

from navmem.episode import Episode, Goal
from navmem.errors import NavmemError
from navmem.sim.base import Action, AgentState, SimConfig, heading_to_quaternion
from navmem.sim.habitat import HabitatSimulator

MAP = Path(__file__).resolve().parents[2] / ".." / "shared" / "ref" / "habitat-sim-test-assets" / \
    "skokloster-castle_topdown_binary.npy"
needs_map = pytest.mark.skipif(not MAP.is_file(), reason="shared/ref is absent")


@pytest.fixture()
def sim() -> HabitatSimulator:
    return HabitatSimulator(SimConfig(width=16, height=12), habitat=habitat_standin.module())


def _episode(start, goal, heading: float = 0.3) -> Episode:
    return Episode("e0", str(MAP), start, heading_to_quaternion(heading), (Goal(goal, radius=1.0),), "go")


@needs_map
def test_configuration_follows_navmems_settings(sim: HabitatSimulator) -> None:
    from navmem.sim.habitat import habitat_configuration

    cfg = habitat_configuration(sim.hs, str(MAP), SimConfig(width=32, height=24, forward_step=0.3, turn_deg=10))
    agent = cfg.agents[0]
    assert [s.uuid for s in agent.sensor_specifications] == ["rgb", "depth", "semantic"]
    assert agent.sensor_specifications[0].resolution == [24, 32]
    assert agent.action_space["move_forward"].actuation.amount == pytest.approx(0.3)
    assert agent.action_space["turn_left"].actuation.amount == pytest.approx(10)
    assert cfg.sim_cfg.enable_physics is False


@needs_map
def test_reset_step_and_quaternions_round_trip(sim: HabitatSimulator) -> None:
    rng = np.random.default_rng(0)
    sim.load_scene(str(MAP))
    start = sim.sample_navigable(rng)
    obs = sim.reset(_episode(start, start, heading=0.3))
    assert obs.rgb.shape == (12, 16, 3) and obs.depth.dtype == np.float32 and obs.semantic.dtype == np.int32
    assert obs.state.heading == pytest.approx(0.3, abs=1e-6)
    obs = sim.step(Action.TURN_LEFT)
    assert obs.state.heading == pytest.approx(0.3 + math.radians(15), abs=1e-6)
    moved = sim.step(Action.MOVE_FORWARD)
    travelled = math.dist(moved.state.position, obs.state.position)
    assert travelled == pytest.approx(0.25, abs=1e-4) or moved.collided
    assert sim.step(Action.STOP).state == moved.state
    placed = sim.set_state(AgentState(start, -1.0))
    assert placed.state.heading == pytest.approx(-1.0, abs=1e-6)
    with pytest.raises(NavmemError, match="off the navmesh"):
        sim.set_state(AgentState((-50.0, 0.0, -50.0), 0.0))


@needs_map
def test_navigation_answers_match_the_floor_plan(sim: HabitatSimulator) -> None:
    from navmem.sim.floorplan import FloorPlanSimulator

    plan = FloorPlanSimulator.from_map(MAP, 0.1)
    sim.load_scene(str(MAP))
    rng = np.random.default_rng(3)
    a, b = plan.sample_navigable(rng), plan.sample_navigable(rng)
    assert sim.geodesic_distance(a, b) == pytest.approx(plan.geodesic_distance(a, b), rel=1e-6)
    assert sim.geodesic_distance(a, [b, a]) == pytest.approx(0.0, abs=0.05)
    assert [i.area_m2 for i in sim.islands()] == pytest.approx([i.area_m2 for i in plan.islands()])
    assert sim.island_of(a) == 0 and sim.island_of((-50.0, 0.0, -50.0)) is None
    path = sim.shortest_path(a, b)
    assert path and math.dist(path[-1], b) < 0.2
    assert sim.snap((a[0] + 0.01, a[1], a[2]), 1.0) is not None
    assert len(sim.navigable_points()) == pytest.approx(plan.islands()[0].area_m2 / 0.01, rel=0.05)


@needs_map
def test_the_oracle_reaches_point_goals_through_the_backend(sim: HabitatSimulator) -> None:
    from navmem.agents.factory import build_agent
    from navmem.eval.rollout import run_episode
    from navmem.sim.floorplan import FloorPlanSimulator
    from navmem.tasks.metrics import success
    from navmem.tasks.pointgoal import sample_pointgoal

    plan = FloorPlanSimulator.from_map(MAP, 0.1, scene_id=str(MAP))
    episodes = sample_pointgoal(plan, 5, seed=1, max_distance=12.0)
    agent = build_agent("oracle", sim, 0)
    assert all(success(run_episode(sim, agent, e, max_steps=300)) for e in episodes)
    sim.close()
    sim.close()


def test_without_habitat_sim_the_error_says_how_to_install(monkeypatch) -> None:
    import importlib

    real = importlib.import_module

    def refuse(name, *args, **kwargs):
        if name == "habitat_sim":
            raise ImportError("no habitat_sim")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(importlib, "import_module", refuse)
    with pytest.raises(NavmemError, match="conda install habitat-sim"):
        HabitatSimulator()


@pytest.mark.habitat
def test_real_habitat_sim_loads_a_test_stage() -> None:
    habitat_sim = pytest.importorskip("habitat_sim")
    stage = MAP.parent / "simple_room.glb"
    sim = HabitatSimulator(SimConfig(width=32, height=32), habitat=habitat_sim)
    try:
        sim.load_scene(str(stage))
    except NavmemError as exc:  # a stage without a baked navmesh
        pytest.skip(str(exc))
    assert sim.bounds()[0][0] <= sim.bounds()[1][0]
    sim.close()
