"""HM3D and MP3D semantic annotations on synthetic scenes in their published layouts (tests/scene/semantic_scenes.py)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from navmem.errors import NavmemError
from navmem.scene.semantics import (
    load_scene_semantics,
    read_hm3d_semantic_txt,
    read_mp3d_house,
    semantic_files,
)
from navmem.sim.base import AgentState, SimConfig
from semantic_scenes import ANNOTATED, BOXES, habitat_box, write_hm3d, write_mp3d, write_render_mesh

pytest.importorskip("trimesh")


@pytest.fixture(params=["hm3d", "mp3d"])
def annotated_room(request: pytest.FixtureRequest, tmp_path: Path) -> tuple[str, Path]:
    write_render_mesh(tmp_path)
    return request.param, (write_hm3d if request.param == "hm3d" else write_mp3d)(tmp_path)


def _expected_ids(triangles: np.ndarray) -> np.ndarray:
    """Each face's object by which box (in habitat's frame) holds its centroid: independent of the colours."""
    centroids = triangles.mean(axis=1)
    expected = np.full(len(centroids), -1)
    for name in ANNOTATED:
        lo, hi = habitat_box(name)
        inside = np.all((centroids >= lo - 1e-4) & (centroids <= hi + 1e-4), axis=1)
        expected[inside] = BOXES[name][4]
    return expected


def test_every_face_gets_its_objects_id_and_category(annotated_room: tuple[str, Path]) -> None:
    source, scene = annotated_room
    semantics = load_scene_semantics(scene)
    assert semantics is not None and semantics.source == source
    assert np.array_equal(semantics.mesh.instance, _expected_ids(semantics.mesh.triangles))
    names = {"hm3d": {1: "floor", 7: "cabinet", 9: "table, dining"}, "mp3d": {1: "floor", 7: "cabinet", 9: "table"}}
    assert semantics.categories() == names[source]


def test_scene_objects_are_the_annotated_boxes_in_habitats_frame(annotated_room: tuple[str, Path]) -> None:
    semantics = load_scene_semantics(annotated_room[1])
    objects = {o.instance_id: o for o in semantics.scene_objects()}
    assert sorted(objects) == sorted(BOXES[n][4] for n in ANNOTATED)
    lo, hi = habitat_box("cabinet")
    cabinet = objects[7]
    assert cabinet.position == pytest.approx(((lo[0] + hi[0]) / 2, lo[1], (lo[2] + hi[2]) / 2), abs=1e-5)
    assert cabinet.size == pytest.approx(hi - lo, abs=1e-5)


def test_the_semantic_sensor_shows_the_annotated_ids(annotated_room: tuple[str, Path]) -> None:
    from navmem.sim.floorplan import FloorPlanSimulator

    config = SimConfig(width=128, height=128, grid_cell=0.1)
    sim = FloorPlanSimulator.from_mesh(annotated_room[1], config)
    try:
        assert sorted(sim.scene_graph().categories().values()) == ["cabinet", "floor", sorted(
            load_scene_semantics(annotated_room[1]).categories().values())[-1]]
        # the cabinet stands at habitat (1.5, -1.0): from (-0.5, -1.0), facing +x (heading -pi/2), it fills the centre
        obs = sim.set_state(AgentState((-0.5, 0.0, -1.0), -math.pi / 2))
        assert obs.semantic[64, 64] == 7
        assert obs.depth[64, 64] == pytest.approx(1.75, abs=0.05)  # its near face at x = 1.25
        assert obs.semantic[-1, 64] == 1  # the floor below
        # the render mesh's colours, not the code colours: the cabinet is brown in RGB
        r, g, b = (int(c) for c in obs.rgb[64, 64])
        assert r > g > b
        # beside the cabinet, the unannotated wall is -1 in the semantic image but drawn in RGB
        wall = obs.semantic[40:90, 100:128] == -1
        assert wall.any() and obs.rgb[40:90, 100:128][wall].max() > 0
    finally:
        sim.close()


def test_scene_verb_lists_the_annotated_objects(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from navmem.cli.main import main

    write_render_mesh(tmp_path)
    scene = write_hm3d(tmp_path)
    assert main(["scene", str(scene), "--out", str(tmp_path / "out")]) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["objects"] == 3 and line["categories"] == ["cabinet", "floor", "table, dining"]
    assert (tmp_path / "out" / "view_0.png").is_file()


def test_a_scene_without_annotations_has_none(tmp_path: Path) -> None:
    assert load_scene_semantics(write_render_mesh(tmp_path)) is None


def test_a_stage_config_names_its_semantic_files(tmp_path: Path) -> None:
    write_render_mesh(tmp_path)
    write_hm3d(tmp_path)
    for name in ("room.semantic.glb", "room.semantic.txt"):
        (tmp_path / name).rename(tmp_path / ("other" + name.removeprefix("room")))
    config = tmp_path / "room.stage_config.json"
    config.write_text(json.dumps({"render_asset": "room.glb", "semantic_asset": "other.semantic.glb",
                                  "semantic_descriptor_filename": "other.semantic.txt"}))
    assert semantic_files(config)[0] == "hm3d"
    assert load_scene_semantics(config).categories()[7] == "cabinet"
    config.write_text(json.dumps({"render_asset": "room.glb", "semantic_asset": "other.semantic.glb"}))
    with pytest.raises(NavmemError, match="semantic_descriptor_filename"):
        semantic_files(config)


def test_half_a_pair_is_refused_by_name(tmp_path: Path) -> None:
    scene = write_render_mesh(tmp_path)
    write_hm3d(tmp_path)
    (tmp_path / "room.semantic.glb").unlink()
    with pytest.raises(NavmemError, match=r"room.semantic.glb"):
        load_scene_semantics(scene)


def test_hm3d_table_reads_quoted_names_and_refuses_bad_rows(tmp_path: Path) -> None:
    good = tmp_path / "a.semantic.txt"
    good.write_text('HM3D Semantic Annotations\n1,5f517d,"wall",0\n2,A500B5,"Kitchen  Cabinet, Lower",3\n')
    objects = read_hm3d_semantic_txt(good)
    assert objects[1].color == (0x5F, 0x51, 0x7D) and objects[2].category == "Kitchen  Cabinet, Lower"
    assert objects[2].region == 3
    cases = {"first line": "not a header\n1,5f517d,\"wall\",0\n",
             ":2: expected": "HM3D Semantic Annotations\n1,5f517d,\"wall\"\n",
             ":3: colour": "HM3D Semantic Annotations\n1,5f517d,\"wall\",0\n2,5f51,\"door\",0\n",
             ":3: object id 1 appears twice": "HM3D Semantic Annotations\n1,5f517d,\"wall\",0\n1,000001,\"door\",0\n"}
    for message, text in cases.items():
        bad = tmp_path / "bad.semantic.txt"
        bad.write_text(text)
        with pytest.raises(NavmemError, match=message):
            read_hm3d_semantic_txt(bad)


def test_mp3d_house_reads_both_category_mappings_and_refuses_bad_rows(tmp_path: Path) -> None:
    write_mp3d(tmp_path)
    house = tmp_path / "room.house"
    assert {o.category for o in read_mp3d_house(house).values()} == {"floor", "cabinet", "table"}
    assert {o.category for o in read_mp3d_house(house, mapping="raw").values()} == {"floor", "kitchen cabinet",
                                                                                     "dining table"}
    text = house.read_text()
    house.write_text(text.replace("O 7 0 1", "O 7 0 5"))
    with pytest.raises(NavmemError, match="category 5"):
        read_mp3d_house(house)
    house.write_text(text.replace("O 7 0 1", "O x 0 1"))
    with pytest.raises(NavmemError, match=r"room.house:\d+: a malformed O row"):
        read_mp3d_house(house)
    house.write_text("ASCII 1.0\n")
    with pytest.raises(NavmemError, match="ASCII 1.1"):
        read_mp3d_house(house)
    with pytest.raises(NavmemError, match="mapping"):
        read_mp3d_house(house, mapping="nyu40")


def test_closed_furniture_taller_than_the_agent_is_not_walkable(tmp_path: Path) -> None:
    from navmem.scene.mesh import load_mesh_scene
    from navmem.sim.mesh_floors import walkable_floors

    floor = walkable_floors(load_mesh_scene(write_render_mesh(tmp_path)), cell=0.1)[0]
    for name in ("cabinet", "table"):  # the cabinet (2 m, taller than the agent) as well as the table
        lo, hi = habitat_box(name)
        assert not floor.is_navigable(((lo[0] + hi[0]) / 2, 0.0, (lo[2] + hi[2]) / 2))
    # standable: the 6 m x 4 m floor less both footprints (0.25 and 0.96 m^2), to the grid's rasterisation
    standable = float((~floor.occupied).sum()) * floor.cell**2
    assert standable == pytest.approx(24.0 - 0.25 - 0.96, abs=0.5)


def test_objectnav_episodes_on_an_annotated_scene_file(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                       annotated_room: tuple[str, Path]) -> None:
    """`navmem episodes --task objectnav --scene FILE`, then the oracle plays them through `navmem eval`."""
    from navmem.cli.main import main
    from navmem.episode import load_episodes

    scene = str(annotated_room[1])
    out = tmp_path / "e"
    assert main(["episodes", "--task", "objectnav", "--scene", scene, "--count", "4", "--min-distance", "1",
                 "--size", "64", "--out", str(out)]) == 0
    episodes = load_episodes(out / "episodes.json.gz")
    assert 1 <= len(episodes) <= 4 and all(e.scene_id == scene and "/" not in e.episode_id for e in episodes)
    assert {e.goals[0].category for e in episodes} <= {"cabinet", "table", "table, dining"}
    assert main(["eval", "--agent", "oracle", "--episodes", str(out / "episodes.json.gz"), "--out",
                 str(tmp_path / "run"), "--workers", "1", "--size", "64"]) == 0
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["success_rate"] == 1.0
    capsys.readouterr()


def test_objectnav_on_a_scene_without_objects_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from navmem.cli.main import main

    scene = write_render_mesh(tmp_path)
    for path, message in ((str(scene), "no annotated objects"), (str(tmp_path / "map.npy"), "occupancy map")):
        assert main(["episodes", "--task", "objectnav", "--scene", path, "--count", "2", "--out",
                     str(tmp_path / "x")]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
