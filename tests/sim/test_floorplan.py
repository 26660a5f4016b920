"""Real floor plans (habitat-sim's rasterised navmeshes): islands and areas as habitat records them, geodesic tasks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from navmem.errors import NavmemError
from navmem.sim.floorplan import FloorPlanSimulator
from navmem.sim.grid_builders import grid_from_occupancy

ASSETS = Path(__file__).resolve().parents[2] / ".." / "shared" / "ref" / "habitat-sim-test-assets"
needs_assets = pytest.mark.skipif(not ASSETS.is_dir(), reason="shared/ref is absent")
# habitat-sim's own tests record these navmesh island areas (m²)
RECORDED = {"skokloster-castle": 226.66, "van-gogh-room": 7.305}


@needs_assets
@pytest.mark.parametrize("scene", sorted(RECORDED))
def test_islands_match_habitats_recorded_navmesh(scene: str) -> None:
    sim = FloorPlanSimulator.from_map(ASSETS / f"{scene}_topdown_binary.npy", 0.1)
    islands = sim.islands()
    # habitat's own island raster: one island at the rasterised height for both scenes
    habitat = np.load(ASSETS / f"{scene}_topdown_islands.npy")
    assert len(islands) == len(set(np.unique(habitat)) - {-1}) == 1
    assert islands[0].area_m2 == pytest.approx(RECORDED[scene], rel=0.05)
    # the grid's navigable cells are the map's, less fragments that touch it only at a corner
    binary = np.load(ASSETS / f"{scene}_topdown_binary.npy")
    inner = sim.navgrid.navigable[3:-3, 3:-3]
    assert inner.shape == binary.shape and not (inner & ~binary).any()
    assert (binary & ~inner).sum() <= 2


@needs_assets
def test_oracle_solves_100_geodesic_episodes_on_skokloster() -> None:
    from navmem.agents.factory import build_agent
    from navmem.eval.rollout import run_episode
    from navmem.tasks.metrics import spl, success
    from navmem.tasks.pointgoal import sample_pointgoal

    sim = FloorPlanSimulator.from_map(ASSETS / "skokloster-castle_topdown_binary.npy", 0.1)
    episodes = sample_pointgoal(sim, 100, seed=0)
    assert len({e.episode_id for e in episodes}) == 100
    assert all(1.0 <= e.geodesic_distance <= 30.0 and sim.is_navigable(e.goals[0].position) for e in episodes)
    agent = build_agent("oracle", sim, 0)
    results = [run_episode(sim, agent, e) for e in episodes]
    assert np.mean([success(r) for r in results]) == 1.0
    assert np.mean([spl(r) for r in results]) >= 0.98


def test_geodesic_on_a_small_map_matches_the_corridor_length() -> None:
    mask = np.zeros((5, 40), bool)
    mask[1:4, 1:39] = True  # a 3.8 m corridor of 0.1 m cells
    sim = FloorPlanSimulator(grid_from_occupancy(mask, 0.1), "corridor")
    assert sim.geodesic_distance((0.2, 0.0, 0.25), (3.7, 0.0, 0.25)) == pytest.approx(3.5, abs=0.05)
    assert sim.islands()[0].area_m2 == pytest.approx(3 * 38 * 0.01)


@pytest.mark.parametrize("bad, message", [
    (np.zeros((2, 2, 2), bool), "2-D"),
    (np.full((4, 4), 2), "0/1"),
    (np.zeros((0, 4), bool), "non-empty"),
])
def test_bad_maps_are_refused(bad: np.ndarray, message: str) -> None:
    with pytest.raises(NavmemError, match=message):
        grid_from_occupancy(bad, 0.1)
    with pytest.raises(NavmemError, match="cell size"):
        grid_from_occupancy(np.ones((4, 4), bool), 0.0)


def test_an_episode_of_another_scene_is_refused() -> None:
    from navmem.episode import Episode, Goal

    sim = FloorPlanSimulator(grid_from_occupancy(np.ones((20, 20), bool), 0.1), "room")
    episode = Episode("e", "house_00001", (1.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0), (Goal((1.5, 0.0, 1.5)),), "go")
    with pytest.raises(NavmemError, match="house_00001"):
        sim.reset(episode)


@needs_assets
def test_scene_verb_prints_islands_and_writes_a_map(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from navmem.cli.main import main

    path = ASSETS / "van-gogh-room_topdown_binary.npy"
    assert main(["scene", str(path), "--cell-size", "0.1", "--out", str(tmp_path / "s")]) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["floors"] == 1 and len(line["islands"]) == 1
    assert line["islands"][0]["area_m2"] == pytest.approx(7.305, rel=0.05)
    assert (tmp_path / "s" / "topdown.png").stat().st_size > 0


@needs_assets
@pytest.mark.parametrize("scene, flags", [
    ("skokloster-castle_topdown_binary.npy", ["--cell-size", "0.1", "--count", "20"]),
    ("simple_room.stage_config.json", ["--count", "3", "--max-distance", "6"]),  # the GLB with its up axis
], ids=["floor-plan", "glb-stage"])
def test_navmem_eval_plays_point_goals_on_scene_files(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                       scene: str, flags: list[str]) -> None:
    """`navmem episodes --task pointgoal --scene FILE`, then `navmem eval` on them as on houses."""
    from navmem.cli.main import main
    from navmem.episode import load_episodes

    path = str(ASSETS / scene)
    assert main(["episodes", "--task", "pointgoal", "--scene", path, *flags, "--out", str(tmp_path / "e")]) == 0
    episodes = load_episodes(tmp_path / "e" / "episodes.json.gz")
    assert all(e.scene_id.startswith(path) for e in episodes) and "/" not in episodes[0].episode_id
    assert main(["eval", "--agent", "oracle", "--episodes", str(tmp_path / "e" / "episodes.json.gz"),
                 "--out", str(tmp_path / "run"), "--workers", "1", "--size", "64"]) == 0
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["num_episodes"] == len(episodes) and metrics["success_rate"] == 1.0
    assert metrics["spl"] >= 0.95
    capsys.readouterr()


def test_scene_ids_name_their_files_and_cell_sizes() -> None:
    from navmem.sim.scenes import floor_plan_scene_id, scene_file

    assert scene_file(floor_plan_scene_id("maps/a.npy", 0.1)) == (Path("maps/a.npy"), 0.1)
    assert scene_file("x/simple_room.glb") == (Path("x/simple_room.glb"), None)
    assert scene_file("house_00004") is None
    with pytest.raises(NavmemError, match="needs its cell size"):
        scene_file("maps/a.npy")
