"""The frontier-subgoal pipeline: labels re-derived independently from the true grid and re-rendered views."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from data_helpers import episode_steps, module_sim, step_pose, visible_objects

from navmem.data.pipelines.explorer import FRONTIER_SNAP
from navmem.data.pipelines.frontier import generate_shard
from navmem.data.pipelines.frontier_config import FrontierConfig
from navmem.data.store.shard import EPISODE_COLUMNS, SAMPLE_COLUMNS, STEP_COLUMNS
from navmem.errors import NavmemError
from navmem.policies.coordinates import parse_coordinate
from navmem.scene.generate import generate_house
from navmem.scene.house import scene_id_for_seed
from navmem.sim.base import Action, AgentState, SimConfig
from navmem.sim.occupancy import MapConfig, OccupancyMap
from navmem.tasks.goals import EXCLUDED_CATEGORIES, NEAR_DISTANCE, describe_object, goal_candidates, snap_goal

SIZE = 64
HOUSES = (4, 9)
CONFIG = FrontierConfig(seed=1, episodes_per_house=6, size=SIZE)


sim = module_sim(SimConfig(width=SIZE, height=SIZE))


@pytest.fixture(scope="module")
def shards(sim) -> dict:
    return {h: generate_shard(scene_id_for_seed(h), CONFIG, sim) for h in HOUSES}


def _samples(shards) -> list[tuple[int, dict, dict]]:
    return [(h, s, json.loads(s["extra_json"])) for h, sh in shards.items() for s in sh.samples]


def _min_px(cfg: FrontierConfig) -> int:
    return max(1, math.ceil(cfg.min_target_fraction * SIZE * SIZE))


def test_shard_rows_have_the_contract_columns(shards) -> None:
    for shard in shards.values():
        assert shard.episodes and shard.samples
        assert all(tuple(sorted(r)) == tuple(sorted(EPISODE_COLUMNS)) for r in shard.episodes)
        assert all(tuple(sorted(r)) == tuple(sorted(STEP_COLUMNS)) for r in shard.steps)
        assert all(tuple(sorted(r)) == tuple(sorted(SAMPLE_COLUMNS)) for r in shard.samples)
        ids = [s["sample_id"] for s in shard.samples]
        assert len(ids) == len(set(ids))
        for ep in shard.episodes:
            frames = shard.frames[ep["episode_id"]]
            assert frames.dtype == np.uint8 and frames.shape[1:] == (SIZE, SIZE, 3)
            assert ep["num_steps"] == len(episode_steps(shard, ep["episode_id"]))
            assert ep["pipeline"] == "frontier" and ep["split"] in ("train", "val_unseen")


def test_chosen_frontier_is_least_cost_at_the_configured_rate(shards) -> None:
    """Where there is a choice, 'is best' is a Bernoulli(p_best) draw: within 3 sigma of p_best, at least."""
    multi = [e for _, s, e in _samples(shards) if s["answer_kind"] == "frontier" and len(e["frontiers"]) > 1]
    n = len(multi)
    assert n >= 40
    rate = sum(e["is_best"] for e in multi) / n
    tol = 3 * math.sqrt(CONFIG.p_best * (1 - CONFIG.p_best) / n)
    assert rate >= CONFIG.p_best - tol
    assert abs(rate - CONFIG.p_best) <= tol
    for e in multi:  # a non-best choice happens exactly when the draw said so
        assert e["is_best"] == e["drew_best"]


@pytest.mark.parametrize("p_best", [0.0, 1.0])
def test_p_best_extremes(sim, p_best: float) -> None:
    shard = generate_shard(scene_id_for_seed(9), FrontierConfig(seed=3, episodes_per_house=2, size=SIZE, p_best=p_best), sim)
    multi = [json.loads(s["extra_json"]) for s in shard.samples if s["answer_kind"] == "frontier"]
    multi = [e for e in multi if len(e["frontiers"]) > 1]
    assert multi
    assert all(e["is_best"] == bool(p_best) for e in multi)


def test_frontier_costs_match_the_true_geodesic(sim, shards) -> None:
    """Costs recomputed with the simulator's geodesic distance; the best is their argmin; the answer is the choice."""
    checked = 0
    for h, s, e in _samples(shards)[::4]:  # every fourth sample: each frontier costs a fresh field here
        if s["answer_kind"] != "frontier":
            continue
        sim.load_scene(f"house_{h:05d}")
        house = sim.house
        steps = episode_steps(shards[h], s["episode_id"])
        agent = step_pose(steps[e["decision_step"]]).position
        targets = [snap_goal(sim, house.object(i)) for i in e["goal_object_ids"]]
        costs = []
        for fx, fy in e["frontiers"]:
            f = (fx, 0.0, fy)
            assert sim.navgrid.is_navigable(f)
            costs.append(sim.geodesic_distance(agent, f) + sim.geodesic_distance(f, targets))
        # Fast marching from the other end differs by up to ~1% (discretisation), not more.
        assert costs == pytest.approx(e["costs"], rel=0.01, abs=0.05)
        assert costs[e["best"]] <= min(costs) * 1.01 + 0.05
        parsed = parse_coordinate(s["answer"])
        assert parsed.ok and parsed.kind == "frontier"
        assert (parsed.x, parsed.y) == pytest.approx(tuple(e["frontiers"][e["chosen"]]), abs=0.006)
        assert (s["answer_x"], s["answer_y"]) == pytest.approx(tuple(e["frontiers"][e["chosen"]]))
        assert min(e["agent_costs"]) >= CONFIG.min_frontier_distance
        checked += 1
    assert checked >= 10


def test_frontiers_lie_on_the_explored_boundary(sim, shards) -> None:
    """Rebuild the map from the recorded poses' depth; every frontier is next to a frontier cell of it."""
    shard = shards[HOUSES[0]]
    sim.load_scene(f"house_{HOUSES[0]:05d}")
    ep = max(shard.episodes, key=lambda r: r["num_steps"])
    steps = episode_steps(shard, ep["episode_id"])
    decisions = {e["decision_step"]: e for s, e in ((s, json.loads(s["extra_json"])) for s in shard.samples)
                 if s["episode_id"] == ep["episode_id"] and s["answer_kind"] == "frontier"}
    assert decisions
    omap = OccupancyMap(step_pose(steps[0]).position, sim.config, MapConfig(cell=CONFIG.map_cell))
    for t, step in enumerate(steps[: max(decisions) + 1]):
        obs = sim.set_state(step_pose(step))
        omap.integrate(obs.depth, obs.state)
        if t in decisions:
            rows, cols = np.nonzero(omap.frontiers())
            xs = omap.origin[0] + (cols + 0.5) * omap.config.cell
            zs = omap.origin[1] + (rows + 0.5) * omap.config.cell
            for fx, fy in decisions[t]["frontiers"]:
                assert np.min(np.hypot(xs - fx, zs - fy)) <= FRONTIER_SNAP + omap.config.cell


def test_target_answers_follow_a_sighting(sim, shards) -> None:
    """Target answers: within 0.5 m of the target's snapped point and shown by a memory frame; frontier
    answers: no memory frame shows any target."""
    min_px = _min_px(CONFIG)
    seen_cache: dict[tuple, set] = {}
    kinds = set()
    for h, s, e in _samples(shards):
        sim.load_scene(f"house_{h:05d}")
        steps = episode_steps(shards[h], s["episode_id"])
        by_frame = {st["frame_index"]: st for st in steps}
        assert s["memory_frames"] == [st["frame_index"] for st in steps[: e["decision_step"] + 1]]
        visible = set()
        for fi in s["memory_frames"]:
            key = (h, s["episode_id"], fi)
            if key not in seen_cache:
                seen_cache[key] = visible_objects(sim, by_frame[fi], min_px)
            visible |= seen_cache[key]
        targets = set(e["goal_object_ids"])
        kinds.add(s["answer_kind"])
        if s["answer_kind"] == "target":
            tid = e["target_object_id"]
            assert tid in targets and tid in visible
            p = snap_goal(sim, sim.house.object(tid))
            assert math.hypot(s["answer_x"] - p[0], s["answer_y"] - p[2]) <= 0.5
            parsed = parse_coordinate(s["answer"])
            assert parsed.ok and parsed.kind == "target"
            assert math.hypot(parsed.x - p[0], parsed.y - p[2]) <= 0.5
        else:
            assert not (visible & targets)
    assert kinds == {"frontier", "target"}


def test_goal_kinds_state_true_facts(sim, shards) -> None:
    seen_kinds = set()
    for h, shard in shards.items():
        sim.load_scene(f"house_{h:05d}")
        house = sim.house
        eligible = goal_candidates(sim)
        for ep in shard.episodes:
            goal = json.loads(ep["info_json"])["goal"]
            seen_kinds.add(goal["kind"])
            objs = [house.object(i) for i in goal["object_ids"]]
            assert all(o.category == goal["category"] and o.category not in EXCLUDED_CATEGORIES for o in objs)
            if goal["kind"] == "category":
                art = "an" if goal["category"][0] in "aeiou" else "a"
                assert ep["instruction"] == f"find {art} {goal['category']}"
                assert set(goal["object_ids"]) == {i for i in eligible if house.object(i).category == goal["category"]}
            elif goal["kind"] == "description":
                (o,) = objs
                _assert_true_description(house, o, ep["instruction"], goal["facts"])
            else:
                (o,) = objs
                x, y, z, heading = goal["image_pose"]
                frames = shard.frames[ep["episode_id"]]
                obs = sim.set_state(AgentState((x, y, z), heading))
                assert np.array_equal(frames[0], obs.rgb)
                assert np.count_nonzero(obs.semantic == o.instance_id) / obs.semantic.size >= CONFIG.min_image_fraction
                assert all(s["goal_image_frame"] == 0 for s in shard.samples if s["episode_id"] == ep["episode_id"])
    assert seen_kinds == {"category", "description", "image"}


def _assert_true_description(house, o, text: str, f: dict) -> None:
    """Every claim of a description holds in the scene graph, and no other object fits them all."""
    rooms = {r.room_id: r.kind for r in house.rooms}
    assert (f["color"], f["material"], f["room"]) == (o.color_name, o.material_name, rooms[o.room_id])
    assert text.startswith(f"find the {o.color_name} {o.material_name} {o.category} in the {rooms[o.room_id]}")
    claim = (o.category, f["color"], f["material"], f["room"])
    twins = [x for x in house.objects if x.instance_id != o.instance_id
             and (x.category, x.color_name, x.material_name, rooms.get(x.room_id)) == claim]
    if f["near"] is None:
        assert text == f"find the {o.color_name} {o.material_name} {o.category} in the {rooms[o.room_id]}"
    else:
        anchor = house.object(f["near_id"])
        assert anchor.category == f["near"] and anchor.room_id == o.room_id
        assert math.dist(anchor.position[::2], o.position[::2]) <= NEAR_DISTANCE
        assert text.endswith(f" next to the {f['near']}")
        assert sum(a.category == f["near"] for a in house.objects if a.room_id == o.room_id) == 1
        twins = [x for x in twins if any(
            a.category == f["near"] and a.room_id == x.room_id
            and math.dist(a.position[::2], x.position[::2]) <= NEAR_DISTANCE for a in house.objects)]
    assert not twins  # the description names exactly one object


def test_descriptions_over_many_houses_are_true_and_unique() -> None:
    nears = 0
    for seed in range(6):
        house = generate_house(seed)
        for o in house.objects:
            if o.category in EXCLUDED_CATEGORIES:
                continue
            described = describe_object(house, o)
            if described is not None:
                _assert_true_description(house, o, *described)
                nears += described[1]["near"] is not None
    assert nears > 0


def test_steps_replay_exactly(sim, shards) -> None:
    """Re-running the recorded actions from the start reproduces every pose and frame; success ends in STOP."""
    h = HOUSES[1]
    sim.load_scene(f"house_{h:05d}")
    shard = shards[h]
    for ep in shard.episodes:
        steps = episode_steps(shard, ep["episode_id"])
        frames = shard.frames[ep["episode_id"]]
        obs = sim.set_state(step_pose(steps[0]))
        for t, step in enumerate(steps):
            assert obs.state.position == pytest.approx((step["x"], step["y"], step["z"]), abs=1e-9)
            assert np.array_equal(frames[step["frame_index"]], obs.rgb)
            if t + 1 < len(steps):
                assert step["action"] in (1, 2, 3)
                obs = sim.step(Action(step["action"]))
        info = json.loads(ep["info_json"])
        if info["outcome"] == "success":
            assert steps[-1]["action"] == int(Action.STOP)
            targets = [snap_goal(sim, sim.house.object(i)) for i in info["goal"]["object_ids"]]
            assert sim.geodesic_distance(obs.state.position, targets) <= CONFIG.success_radius


def test_same_config_same_shard(sim) -> None:
    cfg = FrontierConfig(seed=5, episodes_per_house=2, size=SIZE, max_steps=120)
    a, b = generate_shard(scene_id_for_seed(9), cfg, sim), generate_shard(scene_id_for_seed(9), cfg, sim)
    assert (a.episodes, a.steps, a.samples, a.rejected) == (b.episodes, b.steps, b.samples, b.rejected)
    assert a.frames.keys() == b.frames.keys()
    assert all(np.array_equal(a.frames[k], b.frames[k]) for k in a.frames)
    c = generate_shard(scene_id_for_seed(9), FrontierConfig(seed=6, episodes_per_house=2, size=SIZE, max_steps=120), sim)
    assert c.steps != a.steps


def test_bad_configs_are_rejected(sim) -> None:
    with pytest.raises(NavmemError, match="size=32"):
        generate_shard(scene_id_for_seed(4), FrontierConfig(size=32), sim)
    with pytest.raises(NavmemError, match="p_best"):
        generate_shard(scene_id_for_seed(4), FrontierConfig(size=SIZE, p_best=1.5), sim)
    with pytest.raises(NavmemError, match="goal_kinds"):
        generate_shard(scene_id_for_seed(4), FrontierConfig(size=SIZE, goal_kinds=("smell",)), sim)


@pytest.mark.parametrize("field, value, expected", [
    ("max_steps", 0, "FrontierConfig: max_steps must be >= 1"),
    ("decision_interval", 0, "decision_interval must be >= 1"),
    ("attempts_per_episode", 0, "FrontierConfig: attempts_per_episode must be >= 1"),
    ("episodes_per_house", 0, "episodes_per_house must be >= 1"),
    ("p_best", float("nan"), "p_best must lie in [0, 1]"),
    ("map_cell", 0.0, "map_cell must lie in (0, 1]"),
    ("min_distance", float("inf"), "need 0 <= min_distance <= max_distance"),
    ("goal_kinds", (), "goal_kinds () must be a non-empty subset"),
    ("current_views", 13, "current_views must lie in 0..12"),
], ids=["step-cap-0", "interval-0", "no-attempts", "no-episodes", "nan-p-best", "zero-cell", "inf-distance",
        "no-goal-kinds", "too-many-views"])
def test_frontier_configs_that_cannot_yield_a_sample_are_refused(field: str, value, expected: str) -> None:
    """Refused at construction, before any house is loaded, naming the setting."""
    with pytest.raises(NavmemError) as info:
        FrontierConfig(**{field: value})
    assert expected in str(info.value) and "\n" not in str(info.value)


def test_current_views_are_the_decision_pose_turned_in_place(sim) -> None:
    """Each decision's views: its own frame, then renders at +90/+180/+270 degrees; the trajectory is unchanged."""
    plain = FrontierConfig(seed=5, episodes_per_house=2, size=SIZE, max_steps=120)
    looked = FrontierConfig(seed=5, episodes_per_house=2, size=SIZE, max_steps=120, current_views=4)
    scene = scene_id_for_seed(9)
    a, b = generate_shard(scene, plain, sim), generate_shard(scene, looked, sim)
    pose = lambda rows: [{k: v for k, v in r.items() if k != "frame_index"} for r in rows]  # noqa: E731
    assert pose(a.steps) == pose(b.steps) and [s["answer"] for s in a.samples] == [s["answer"] for s in b.samples]
    sim.load_scene(scene)
    assert b.samples
    for row in b.samples:
        extra = json.loads(row["extra_json"])
        views = extra["current_views"]
        steps = episode_steps(b, row["episode_id"])
        step = steps[extra["decision_step"]]
        assert views[0][0] == row["memory_frames"][-1] == step["frame_index"]
        frames = b.frames[row["episode_id"]]
        for k, (frame, heading) in enumerate(views):
            turned = heading - step["heading"] - k * math.pi / 2
            assert abs(math.remainder(turned, 2 * math.pi)) < 1e-9
            pose = AgentState((step["x"], step["y"], step["z"]), heading)
            assert np.array_equal(frames[frame], sim.set_state(pose).rgb)
        assert "current_views" not in json.loads(a.samples[0]["extra_json"])
