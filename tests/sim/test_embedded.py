"""Motion model and EmbeddedSimulator: sliding, collisions, turning, loading, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navmem.episode import Episode, Goal
from navmem.errors import NavmemError
from navmem.scene.house import House
from navmem.sim.base import Action, AgentState, SimConfig, heading_to_quaternion
from navmem.sim.embedded import EmbeddedSimulator
from navmem.sim.grid_builders import grid_from_house
from navmem.sim.motion import MotionModel
from navmem.sim.navgrid import NavGrid

# The wall along z = 0 is 0.1 m thick: cells with centres at z <= 0.05 are blocked (the last at
# z = 0.025), and a centre is navigable more than 0.18 m from it: from the cell [0.20, 0.25).
NAV_EDGE_Z = 0.20


def _episode(house: House, start=(1.02, 0.0, 0.4), heading=0.0, goal=(1.0, 0.0, 3.0)) -> Episode:
    return Episode("ep0", house.scene_id, start, heading_to_quaternion(heading), (Goal(goal, 0.5),), "go")


@pytest.fixture()
def make_sim(fake_renderer):
    def make(house: House) -> EmbeddedSimulator:
        return EmbeddedSimulator(SimConfig(width=8, height=6), house=house, renderer_factory=fake_renderer)

    return make


def test_free_move_and_turns(grid: NavGrid) -> None:
    motion = MotionModel(grid, 0.25, 15.0)
    state = AgentState((2.0, 0.0, 3.0), 0.0)
    moved, hit = motion.step(state, Action.MOVE_FORWARD)
    assert not hit and moved.position == pytest.approx((2.0, 0.0, 2.75))
    left, _ = motion.step(state, Action.TURN_LEFT)
    assert left.heading == pytest.approx(math.radians(15)) and left.position == state.position
    # TURN_LEFT increases the heading: forward becomes (-sin h, 0, -cos h), towards -x.
    moved, _ = motion.step(left, Action.MOVE_FORWARD)
    h = math.radians(15)
    assert moved.position == pytest.approx((2.0 - 0.25 * math.sin(h), 0.0, 3.0 - 0.25 * math.cos(h)))
    s = state
    for _ in range(24):
        s, _ = motion.step(s, Action.TURN_RIGHT)
    assert math.remainder(s.heading - state.heading, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert -math.pi <= s.heading <= math.pi
    assert motion.step(state, Action.STOP) == (state, False)


def test_blocked_move_slides_along_the_wall(grid: NavGrid) -> None:
    motion = MotionModel(grid, 0.25, 15.0)
    # Straight at the wall: the end point is pushed back to the navigable edge (hand computed).
    end, hit = motion.step(AgentState((1.02, 0.0, 0.4), 0.0), Action.MOVE_FORWARD)
    assert hit and end.position == pytest.approx((1.02, 0.0, NAV_EDGE_Z), abs=1e-3)
    again, hit = motion.step(end, Action.MOVE_FORWARD)
    assert hit and again.position == pytest.approx(end.position, abs=1e-3)
    # At 45 degrees towards -x: the x component of the step survives, z stops at the edge.
    end, hit = motion.step(AgentState((2.02, 0.0, 0.35), math.pi / 4), Action.MOVE_FORWARD)
    assert hit and end.position == pytest.approx((2.02 - 0.25 * math.sin(math.pi / 4), 0.0, NAV_EDGE_Z), abs=1e-3)


def test_move_never_crosses_a_thin_obstacle() -> None:
    nav = np.ones((40, 40), dtype=bool)
    nav[:, 20] = False  # one blocked column at x in [1.0, 1.05)
    grid = NavGrid(nav, (0.0, 0.0), 0.05, 0.18)
    motion = MotionModel(grid, 0.25, 15.0)
    start = AgentState((0.9, 0.0, 1.0), -math.pi / 2)  # facing +x
    end, hit = motion.step(start, Action.MOVE_FORWARD)
    assert grid.is_navigable((1.15, 0.0, 1.0))  # the intended end is free, the way there is not
    assert hit and end.position == start.position


def test_reset_step_and_collision_count(house: House, make_sim) -> None:
    sim = make_sim(house)
    obs = sim.reset(_episode(house))
    assert obs.rgb.shape == (6, 8, 3) and obs.depth.dtype == np.float32 and not obs.collided
    assert sim.state().position == (1.02, 0.0, 0.4) and sim.collisions == 0
    hits = [sim.step(a).collided for a in (Action.MOVE_FORWARD, 1, "move_forward", Action.TURN_LEFT, Action.STOP)]
    assert hits == [True, True, True, False, False] and sim.collisions == 3 and sim.steps == 5
    assert sim.step(Action.STOP).state == sim.state()  # STOP does not move
    assert sim.step(0).info["collisions"] == 3
    sim.reset(_episode(house))
    assert sim.collisions == 0 and sim.steps == 0


def test_geodesic_snap_follower_and_set_state(house: House, make_sim) -> None:
    sim = make_sim(house)
    sim.reset(_episode(house))
    assert sim.geodesic_distance((1.0, 0.0, 0.6), (1.0, 0.0, 3.4)) == pytest.approx(2.8, abs=0.01)
    assert sim.snap((5.0, 0.0, 1.0)) is not None and sim.snap((50.0, 0.0, 1.0)) is None
    assert sim.follower.sim is sim and sim.house is house
    obs = sim.set_state(AgentState((3.0, 0.0, 3.0), 7.0))
    assert obs.state.position == (3.0, 0.0, 3.0) and -math.pi <= obs.state.heading <= math.pi
    with pytest.raises(NavmemError, match="off the navigable map"):
        sim.set_state(AgentState((5.0, 0.0, 1.0), 0.0))
    # The follower drives the simulator to the goal.
    goal = (8.0, 0.0, 6.0)
    for _ in range(150):
        action = sim.follower.next_action(sim.state(), goal, 0.5)
        sim.step(action)
        if action == Action.STOP:
            break
    assert sim.geodesic_distance(sim.state().position, goal) < 0.5


def test_errors(house: House, make_sim) -> None:
    sim = make_sim(house)
    with pytest.raises(NavmemError, match="reset"):
        sim.step(Action.MOVE_FORWARD)
    with pytest.raises(NavmemError, match="off the navigable map"):
        sim.reset(_episode(house, start=(5.0, 0.0, 1.0)))
    sim.reset(_episode(house))
    for bad in (7, "jump", 1.5, True):
        with pytest.raises(NavmemError, match="unknown action"):
            sim.step(bad)
    with pytest.raises(NavmemError, match="not a navmem house"):
        sim.reset(Episode("e", "apartment_1", (1.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0), (Goal((1.0, 0.0, 2.0)),), ""))


def test_close_and_reopen(house: House, make_sim) -> None:
    sim = make_sim(house)
    sim.reset(_episode(house))
    first = sim._renderer
    sim.close()
    sim.close()
    assert first.closed
    with pytest.raises(NavmemError, match="closed"):
        sim.step(Action.TURN_LEFT)
    obs = sim.reset(_episode(house))  # reopens for the same house
    assert obs.rgb.shape == (6, 8, 3)


def test_other_scene_is_generated(house: House, make_sim) -> None:
    generate = pytest.importorskip("navmem.scene.generate")
    sim = make_sim(house)
    other = generate.generate_house(11)
    start = grid_from_house(other).sample_navigable(np.random.default_rng(0))
    obs = sim.reset(Episode("g", other.scene_id, start, (0.0, 0.0, 0.0, 1.0), (Goal(start),), ""))
    assert sim.house.scene_id == other.scene_id and obs.state.position == start


def test_navigable_protocol_answers_agree_with_the_grid(house: House, make_sim) -> None:
    """Islands, floors, bounds, sampling and lattice points: checked against the grid's own arrays."""
    sim = make_sim(house)
    sim.reset(_episode(house))
    grid = sim.navgrid
    islands = sim.islands()
    assert [i.index for i in islands] == list(range(grid.num_islands))
    assert islands[0].area_m2 == pytest.approx(grid.island_area(grid.largest_island))
    assert [i.area_m2 for i in islands] == sorted((i.area_m2 for i in islands), reverse=True)
    pts = sim.navigable_points()
    assert len(pts) == int(grid.navigable.sum()) and all(sim.is_navigable(tuple(p)) for p in pts[::50])
    lo, hi = sim.bounds()
    assert (pts[:, 0] >= lo[0]).all() and (pts[:, 0] <= hi[0]).all() and (pts[:, 2] <= hi[2]).all()
    assert sim.floor_heights() == [0.0] and sim.floor_of((1.0, 0.3, 1.0)) == 0
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = sim.sample_navigable(rng, island=0)
        assert sim.island_of(p) == 0
        q = sim.sample_navigable(rng, island=0, within=house.rooms[0].bounds)
        assert house.rooms[0].contains(q[0], q[2]) or min(  # the cell's centre is inside, the jitter may not be
            abs(q[0] - b) for b in house.rooms[0].bounds[::2]) < grid.cell
    assert sim.island_of((-50.0, 0.0, -50.0)) is None
    with pytest.raises(NavmemError, match="island 99 out of range"):
        sim.sample_navigable(rng, island=99)


def test_scene_semantics_and_preview_forward(house: House, make_sim) -> None:
    sim = make_sim(house)
    sim.reset(_episode(house))
    graph = sim.scene_graph()
    assert graph.scene_id == house.scene_id and graph.objects == house.objects and graph.rooms == house.rooms
    obj = house.objects[0]
    assert graph.object(obj.instance_id) == obj and graph.categories()[obj.instance_id] == obj.category
    with pytest.raises(NavmemError, match="no object with instance id 123456"):
        graph.object(123456)
    state = sim.state()
    headings = state.heading + np.radians(np.arange(0, 360, 15))
    ends, collided = sim.preview_forward(state.position, headings)
    for h, end, hit in zip(headings, ends, collided):  # the preview is exactly what a step does
        sim.set_state(AgentState(state.position, float(h)))
        obs = sim.step(Action.MOVE_FORWARD)
        assert obs.state.position == pytest.approx(tuple(end)) and obs.collided == bool(hit)
    d = sim.geodesic_distances(ends, (1.0, 0.0, 3.0))
    assert d == pytest.approx([sim.geodesic_distance(tuple(e), (1.0, 0.0, 3.0)) for e in ends])


def test_embedded_factory_pickles_and_builds_an_empty_simulator() -> None:
    import pickle

    from navmem.sim.embedded import embedded_factory

    factory = pickle.loads(pickle.dumps(embedded_factory(SimConfig(width=8, height=8, renderer="numpy"))))
    sim = factory()
    with pytest.raises(NavmemError, match="no scene loaded"):
        sim.scene_graph()
    sim.close()
