"""The embedded object-goal benchmark: every sampled episode checked against its rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navmem.episode import episodes_to_bytes, load_episodes, save_episodes
from navmem.errors import NavmemError
from navmem.scene.categories import CATEGORIES, SYNONYMS, vocabulary
from navmem.sim.base import AgentState, SimConfig
from navmem.sim.embedded import EmbeddedSimulator
from navmem.tasks.objectnav import ObjectNavConfig, footprint_distance, sample_objectnav

HOUSES = [4, 9, 14]
CONFIG = ObjectNavConfig(size=64)


@pytest.fixture(scope="module")
def sampled():
    return sample_objectnav(HOUSES, 4, seed=0, config=CONFIG)


@pytest.fixture(scope="module")
def sim():
    s = EmbeddedSimulator(config=SimConfig(width=64, height=64))
    yield s
    s.close()


def test_every_house_yields_its_episodes(sampled) -> None:
    assert [r.found for r in sampled.reports] == [4, 4, 4]
    assert len({e.episode_id for e in sampled.episodes}) == 12
    assert all(e.info["task"] == "objectnav" for e in sampled.episodes)


def test_no_target_in_view_from_the_start_at_any_heading(sampled, sim) -> None:
    for e in sampled.episodes:
        sim.load_scene(e.scene_id)
        state = sim.reset(e).state
        targets = set(e.info["object_ids"])
        for k in range(24):  # 15 degree turns: one full turn in place
            sem = sim.set_state(AgentState(state.position, state.heading + math.radians(15 * k))).semantic
            pixels = {int(i): int(c) for i, c in zip(*np.unique(sem, return_counts=True))}
            assert all(pixels.get(i, 0) < math.ceil(CONFIG.min_target_fraction * sem.size) for i in targets), e.episode_id


def test_view_points_are_navigable_and_within_a_metre_of_an_instance(sampled, sim) -> None:
    for e in sampled.episodes:
        sim.load_scene(e.scene_id)
        graph = sim.scene_graph()
        objects = [graph.object(i) for i in e.info["object_ids"]]
        assert all(o.category == e.info["category"] for o in objects)
        views = np.array(e.goals[0].view_points)
        assert len(views) == sum(e.info["view_points_per_object"])
        assert all(sim.is_navigable(tuple(p)) and sim.island_of(tuple(p)) == 0 for p in views)
        # each view point is within 1 m of some instance's footprint (rectangle distance computed here)
        for p in views:
            near = []
            for o in objects:
                dx, dz = p[0] - o.position[0], p[2] - o.position[2]
                c, s = math.cos(o.yaw), math.sin(o.yaw)
                lx, lz = c * dx - s * dz, s * dx + c * dz
                near.append(math.hypot(max(abs(lx) - o.size[0] / 2, 0), max(abs(lz) - o.size[2] / 2, 0)))
            assert min(near) <= CONFIG.view_radius + 1e-9


def test_distance_is_the_geodesic_to_the_nearest_view_point(sampled, sim) -> None:
    for e in sampled.episodes:
        sim.load_scene(e.scene_id)
        each = [sim.geodesic_distance(e.start_position, p) for p in e.goals[0].view_points]
        assert e.geodesic_distance == pytest.approx(min(each), abs=0.01)  # one field for all vs one per point: within a cm
        assert CONFIG.min_distance <= e.geodesic_distance <= CONFIG.max_distance
        assert e.goals[0].radius == 1.0
        assert tuple(e.goals[0].position) in e.goals[0].view_points  # the oracle walks to a real view point


def test_instructions_name_the_category_or_a_synonym(sampled) -> None:
    words = vocabulary()
    names = set()
    for e in sampled.episodes:
        name = e.info["instruction_name"]
        assert e.instruction.endswith(name) and e.instruction.startswith("find a")
        assert words[name] == e.info["category"]
        names.add(name == e.info["category"])
    assert set(SYNONYMS) <= set(CATEGORIES)


def test_footprint_distance_of_a_rotated_rectangle(house) -> None:
    obj = next(o for o in house.objects if o.category and abs(math.sin(o.yaw)) > 0.5)
    x, z = obj.position[0], obj.position[2]
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    # half a metre beyond the object's local +x edge, rotated into the world as `categories.rotate_local` does
    lx = obj.size[0] / 2 + 0.5
    wx, wz = x + c * lx, z - s * lx
    assert footprint_distance(obj, np.array([wx, x]), np.array([wz, z])) == pytest.approx([0.5, 0.0], abs=1e-9)


def test_sampling_is_deterministic_and_files_round_trip(sampled, tmp_path) -> None:
    again = sample_objectnav(HOUSES[:1], 4, seed=0, config=CONFIG)
    first = [e for e in sampled.episodes if e.scene_id == "house_00004"]
    assert episodes_to_bytes(again.episodes) == episodes_to_bytes(first)
    save_episodes(tmp_path / "e.json.gz", first)
    assert load_episodes(tmp_path / "e.json.gz") == first


def test_bad_settings_are_refused() -> None:
    with pytest.raises(NavmemError, match="min_distance <= max_distance"):
        ObjectNavConfig(min_distance=10, max_distance=5)
    with pytest.raises(NavmemError, match="synonym_share"):
        ObjectNavConfig(synonym_share=2.0)
