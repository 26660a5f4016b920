"""GLB scenes without habitat-sim: habitat's axes and scale, walkability against the floor polygons, rendering."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from navmem.errors import NavmemError
from navmem.scene.mesh import axes_rotation, floor_area, load_mesh_scene
from navmem.sim.base import AgentState, SimConfig
from navmem.sim.mesh_floors import walkable_floors

ASSETS = Path(__file__).resolve().parents[2] / ".." / "shared" / "ref" / "habitat-sim-test-assets"
pytestmark = pytest.mark.skipif(not ASSETS.is_dir(), reason="shared/ref is absent")


def _raw_bounds(name: str) -> np.ndarray:
    trimesh = pytest.importorskip("trimesh")
    return np.asarray(trimesh.load(str(ASSETS / name), force="scene").bounds)


def test_z_up_stage_maps_to_habitats_frame() -> None:
    raw = _raw_bounds("simple_room.glb")  # Z-up, front +Y: habitat position = (x, z, -y)
    scene = load_mesh_scene(ASSETS / "simple_room.stage_config.json")
    lo, hi = scene.bounds
    assert lo == pytest.approx([raw[0, 0], raw[0, 2], -raw[1, 1]], abs=1e-4)
    assert hi == pytest.approx([raw[1, 0], raw[1, 2], -raw[0, 1]], abs=1e-4)
    # a bare file is Z-up as habitat takes it: the same as its config says
    assert np.allclose(load_mesh_scene(ASSETS / "simple_room.glb").triangles, scene.triangles)


def test_y_up_stage_keeps_its_axes_and_scale() -> None:
    raw = _raw_bounds("stage_floor1.glb")
    config = json.loads((ASSETS / "stage_floor1.stage_config.json").read_text())
    scene = load_mesh_scene(ASSETS / "stage_floor1.stage_config.json")
    lo, hi = scene.bounds
    scale = np.asarray(config["scale"])
    assert lo == pytest.approx(raw[0] * scale, abs=1e-4) and hi == pytest.approx(raw[1] * scale, abs=1e-4)


def test_axes_rotation_is_a_rotation_and_refuses_bad_axes() -> None:
    r = axes_rotation((0, 0, 1), (0, 1, 0))
    assert np.allclose(r @ r.T, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
    assert np.allclose(r @ [1, 2, 3], [1, 3, -2])
    with pytest.raises(NavmemError, match="perpendicular"):
        axes_rotation((0, 0, 1), (0, 0.5, 1))


@pytest.mark.parametrize("stage", ["simple_room.stage_config.json", "stage_floor1.stage_config.json"])
def test_walkable_area_matches_the_floor_polygons(stage: str) -> None:
    scene = load_mesh_scene(ASSETS / stage)
    floors = walkable_floors(scene, cell=0.1)
    main = floors[0]
    standable = float((~main.occupied).sum()) * main.cell**2
    if stage.startswith("simple"):
        # the floor polygons less the plan area of what stands on them within the agent's reach: the
        # walls (closed solids 2 m tall, tops facing up) and a shelf, the upward polygons 0.2..2.5 m up
        floor = floor_area(scene, main.floor_y) - floor_area(scene, main.floor_y + 1.35, tolerance=1.15)
    else:  # rolling ground: every upward polygon is floor
        floor = floor_area(scene)
    assert standable == pytest.approx(floor, rel=0.03)
    assert main.num_islands == 1
    # the navigable part is the standable one less the agent's radius along every edge
    navigable = float(main.navigable.sum()) * main.cell**2
    assert 0.85 * standable < navigable < standable


def test_mesh_scene_renders_rgb_depth_and_instances_at_128() -> None:
    from navmem.sim.floorplan import FloorPlanSimulator

    config = SimConfig(width=128, height=128, grid_cell=0.1)
    sim = FloorPlanSimulator.from_mesh(ASSETS / "simple_room.stage_config.json", config)
    try:
        here = sim.sample_navigable(np.random.default_rng(0), island=0)
        obs = sim.set_state(AgentState(here, 0.0))
        assert obs.rgb.shape == (128, 128, 3) and obs.depth.shape == obs.semantic.shape == (128, 128)
        # a level camera 1.25 m above the floor: the bottom row's rays (1 - 1/128 of the half-height below
        # the axis, hfov 90 on a square image) meet the floor at z-depth 1.25 / (127 / 128)
        floor_id = int(np.bincount(obs.semantic[-1][obs.semantic[-1] >= 0]).argmax())
        centre = obs.depth[-1, 60:68]
        assert np.median(centre) == pytest.approx(config.camera_height / (127 / 128), rel=0.02)
        assert obs.semantic[-1, 64] == floor_id and obs.rgb[-1, 64].max() > 0
        assert obs.depth.max() <= config.max_depth and (obs.semantic == -1).any()  # no ceiling: sky above
        turned = sim.set_state(AgentState(here, math.pi))
        assert not np.array_equal(turned.rgb, obs.rgb) or not np.array_equal(turned.semantic, obs.semantic)
    finally:
        sim.close()


def test_scene_verb_reads_a_stage(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from navmem.cli.main import main

    assert main(["scene", str(ASSETS / "simple_room.stage_config.json"), "--out", str(tmp_path / "s")]) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["islands"][0]["area_m2"] > 90 and (tmp_path / "s" / "view_0.png").is_file()


def test_bad_scene_files_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "x.glb"
    bad.write_bytes(b"not a glb")
    with pytest.raises(NavmemError, match="x.glb"):
        load_mesh_scene(bad)
    cfg = tmp_path / "y.stage_config.json"
    cfg.write_text(json.dumps({"render_asset": "missing.glb"}))
    with pytest.raises(NavmemError, match="missing.glb"):
        load_mesh_scene(cfg)
