"""Lossless conversion between navmem and the habitat formats, and exports that the published readers accept."""

from __future__ import annotations

import dataclasses
import gzip
import json
from pathlib import Path

import interop_fixtures as fixtures
import interop_readers as readers
import pytest

from navmem.episode import load_episodes
from navmem.errors import NavmemError
from navmem.interop.convert import convert, read, write

REF = Path(__file__).resolve().parents[2] / ".." / "shared" / "ref" / "r2r_vlnce_sample.json.gz"


def _json(path: Path):
    return json.loads(gzip.decompress(Path(path).read_bytes()))


def _tree(root: Path) -> dict[str, object]:
    """Every .json.gz under `root` by relative path, decoded."""
    return {p.relative_to(root).as_posix(): _json(p) for p in sorted(root.rglob("*.json.gz"))}


@pytest.mark.skipif(not REF.is_file(), reason="shared/ref is absent")
def test_real_r2r_file_round_trips_with_equal_values(tmp_path: Path) -> None:
    convert(REF, tmp_path / "A", "vlnce-r2r", "navmem")
    (episode,) = load_episodes(tmp_path / "A" / "episodes.json.gz")
    original = _json(REF)["episodes"][0]
    # what the old reader got wrong: the instruction's text, the geodesic distance, the trajectory id
    assert episode.instruction == original["instruction"]["instruction_text"]
    assert episode.geodesic_distance == pytest.approx(original["info"]["geodesic_distance"])
    assert episode.info["interop"]["record"]["trajectory_id"] == original["trajectory_id"]
    assert episode.episode_id == str(original["episode_id"])
    convert(tmp_path / "A", tmp_path / "B", "navmem", "vlnce-r2r")
    (back,) = (tmp_path / "B").glob("*.json.gz")
    assert _json(back) == _json(REF)


def test_rxr_round_trip_keeps_instruction_fields_roles_and_ground_truth(tmp_path: Path) -> None:
    src = fixtures.rxr_dataset(tmp_path / "in")
    convert(src, tmp_path / "A", "vlnce-rxr", "navmem")
    convert(tmp_path / "A", tmp_path / "B", "navmem", "vlnce-rxr")
    assert _tree(tmp_path / "B") == _tree(tmp_path / "in")
    assert sorted(_tree(tmp_path / "B")) == ["val_unseen_guide.json.gz", "val_unseen_guide_gt.json.gz"]


@pytest.mark.parametrize("fmt", ["objectnav", "ovon"])
def test_objectnav_split_round_trips_with_content_files(tmp_path: Path, fmt: str) -> None:
    src = fixtures.objectnav_split(tmp_path / "in", ovon=fmt == "ovon")
    convert(src.parent, tmp_path / "A", fmt, "navmem")
    episodes = load_episodes(tmp_path / "A" / "episodes.json.gz")
    assert len(episodes) == 6 and len({e.episode_id for e in episodes}) == 6  # per-file ids "0".."2" renumbered
    goal = episodes[0].goals[0]
    assert goal.category == "chair" and len(goal.view_points) == 2 and goal.radius == pytest.approx(0.1)
    assert [e.info["interop"]["record"]["episode_id"] for e in episodes][:3] == ["0", "1", "2"]
    convert(tmp_path / "A", tmp_path / "B", "navmem", fmt)
    assert _tree(tmp_path / "B") == _tree(tmp_path / "in" / "val")


def test_goat_round_trip_and_subtasks(tmp_path: Path) -> None:
    src = fixtures.goat_split(tmp_path / "in")
    converted = read(src, "goat")
    goals = converted.episodes[0].goals
    assert [g.category for g in goals] == ["chair", "bed", "tv"]
    assert goals[1].instruction == "the bed by the window" and goals[1].radius == pytest.approx(1.0)
    write(converted, tmp_path / "A", "navmem")
    convert(tmp_path / "A", tmp_path / "B", "navmem", "goat")
    assert _tree(tmp_path / "B") == _tree(tmp_path / "in" / "val_seen")


def test_edited_episode_writes_navmem_values_and_keeps_the_rest(tmp_path: Path) -> None:
    converted = read(fixtures.rxr_dataset(tmp_path / "in"), "vlnce-rxr")
    first = converted.episodes[0]
    converted.episodes[0] = dataclasses.replace(first, start_position=(9.0, 0.5, 9.0))
    write(converted, tmp_path / "B", "vlnce-rxr")
    record = _json(tmp_path / "B" / "val_unseen_guide.json.gz")["episodes"][0]
    assert record["start_position"] == [9.0, 0.5, 9.0]
    assert record["instruction"]["timed_instruction"][0]["word"] == "Go" and record["episode_id"] == 100


def _moveto_episodes(segments: int = 1):
    from navmem.data.pipelines.moveto import sample_moveto_episodes

    return sample_moveto_episodes([3], 3, segments, 0)


def test_navmem_moveto_exports_pass_published_readers(tmp_path: Path) -> None:
    from navmem.episode import save_episodes

    episodes = _moveto_episodes()
    (tmp_path / "own").mkdir()
    save_episodes(tmp_path / "own" / "episodes.json.gz", episodes)
    for fmt in ("vlnce-r2r", "objectnav", "ovon"):
        convert(tmp_path / "own", tmp_path / fmt, "navmem", fmt)
    (r2r,) = (tmp_path / "vlnce-r2r").glob("*.json.gz")
    loaded = readers.read_vlnce_r2r(r2r)
    assert [e.instruction.instruction_text for e in loaded] == [e.instruction for e in episodes]
    for fmt in ("objectnav", "ovon"):
        (top,) = (tmp_path / fmt).glob("*.json.gz")
        loaded = readers.read_objectnav_split(top)
        assert sorted(e.object_category for e in loaded) == sorted(e.goals[0].category for e in episodes)
        assert all(e.goals and e.goals[0].view_points[0].agent_state.position for e in loaded)
    # back into navmem from the export: the same positions and categories
    back = read(top, "ovon").episodes
    assert sorted(e.start_position for e in back) == sorted(e.start_position for e in episodes)


def test_navmem_chains_export_to_goat(tmp_path: Path) -> None:
    from navmem.episode import save_episodes

    episodes = _moveto_episodes(segments=3)
    (tmp_path / "own").mkdir()
    save_episodes(tmp_path / "own" / "episodes.json.gz", episodes)
    convert(tmp_path / "own", tmp_path / "goat", "navmem", "goat")
    (top,) = (tmp_path / "goat").glob("*.json.gz")
    loaded = readers.read_goat_split(top)
    assert [len(e.tasks) for e in loaded] == [len(e.goals) for e in episodes]


def test_navmem_objectnav_and_lifelong_export_each_instance(tmp_path: Path) -> None:
    """Every instance of an object goal becomes its own ObjectGoal with its own view points; lifelong
    sub-tasks keep their GOAT kind, descriptions and image cameras; reading back measures success the same."""
    from navmem.episode import save_episodes
    from navmem.interop.instances import goal_instances
    from navmem.tasks.lifelong import LifelongTaskConfig, sample_lifelong
    from navmem.tasks.objectnav import ObjectNavConfig, sample_objectnav

    objectnav = sample_objectnav([4, 9], 2, 0, ObjectNavConfig(size=64)).episodes
    lifelong = sample_lifelong([4], 1, seed=1, config=LifelongTaskConfig(size=64, min_subtasks=3,
                                                                         max_subtasks=3)).episodes
    for name, episodes in (("on", objectnav), ("ll", lifelong)):
        (tmp_path / name).mkdir()
        save_episodes(tmp_path / name / "episodes.json.gz", episodes)
    convert(tmp_path / "on", tmp_path / "on_objectnav", "navmem", "objectnav")
    (top,) = (tmp_path / "on_objectnav").glob("*.json.gz")
    loaded = {e.episode_id: e for e in readers.read_objectnav_split(top)}
    content = {k: v for f in (tmp_path / "on_objectnav" / "content").glob("*.json.gz")
               for k, v in _json(f)["goals_by_category"].items()}
    assert any(len(e.info["object_ids"]) > 1 for e in objectnav), "the sample has a multi-instance goal"
    for e in objectnav:
        assert loaded[e.episode_id].object_category == e.goals[0].category
        records = {g["object_id"]: g for g in content[f"{e.scene_id}_{e.goals[0].category}"]}
        assert set(e.info["object_ids"]) <= set(records)
        union = []
        for oid, n in zip(e.info["object_ids"], e.info["view_points_per_object"]):
            views = [tuple(v["agent_state"]["position"]) for v in records[oid]["view_points"]]
            assert len(views) == n
            union += views
        assert sorted(union) == sorted(tuple(p) for p in e.goals[0].view_points)
    back = {e.info["interop"]["record"]["episode_id"] if "interop" in e.info else e.episode_id: e
            for e in read(top, "objectnav").episodes}
    for e in objectnav:
        assert sorted(back[e.episode_id].goals[0].targets) == sorted(e.goals[0].targets)

    convert(tmp_path / "ll", tmp_path / "ll_goat", "navmem", "goat")
    (top,) = (tmp_path / "ll_goat").glob("*.json.gz")
    loaded = {e.episode_id: e for e in readers.read_goat_split(top)}
    (content_file,) = (tmp_path / "ll_goat" / "content").glob("*.json.gz")
    goals = _json(content_file)["goals"]
    kinds = {"category": "object", "description": "description", "image": "image"}
    for e in lifelong:
        tasks = loaded[e.episode_id].tasks
        assert [t[1] for t in tasks] == [kinds[s["kind"]] for s in e.info["subtasks"]]
        for j, (sub, task) in enumerate(zip(e.info["subtasks"], tasks)):
            instances = goal_instances(e, j)
            records = {g["object_id"]: g for g in goals[f"{e.scene_id}_{sub['category']}"]}
            assert {i.object_id for i in instances} <= set(records)
            if sub["kind"] == "description":
                assert records[task[2]]["lang_desc"] == e.goals[j].instruction
            if sub["kind"] == "image":
                (camera,) = [c for c in records[task[2]]["image_goals"] if c["image"] == sub["image"]]
                assert camera["position"][0] == pytest.approx(sub["image_pose"][0])
                assert camera["position"][2] == pytest.approx(sub["image_pose"][2])


@pytest.mark.parametrize("fmt, mutate, field", [
    ("vlnce-r2r", lambda e: e.pop("instruction"), "instruction"),
    ("vlnce-r2r", lambda e: e.__setitem__("instruction", "walk"), "instruction"),
    ("vlnce-r2r", lambda e: e.pop("goals"), "goals"),
    ("vlnce-r2r", lambda e: e.__setitem__("start_rotation", [0, 0, 0, 5]), "start_rotation"),
    ("vlnce-rxr", lambda e: e.pop("scene_id"), "scene_id"),
    ("objectnav", lambda e: e.pop("object_category"), "object_category"),
    ("objectnav", lambda e: e.__setitem__("object_category", "piano"), "goals_by_category"),
    ("goat", lambda e: e.__setitem__("tasks", [["chair", "sniff", 1]]), "tasks[0]"),
    ("goat", lambda e: e.__setitem__("tasks", [["bed", "description", 999]]), "object_id"),
])
def test_malformed_files_get_one_line_errors_naming_the_field(tmp_path: Path, fmt: str, mutate, field: str) -> None:
    if fmt.startswith("vlnce"):
        src = fixtures.rxr_dataset(tmp_path / "in")
    elif fmt == "objectnav":
        src = fixtures.objectnav_split(tmp_path / "in")
        src = next((src.parent / "content").glob("*.json.gz"))
        data = _json(src)
        mutate(data["episodes"][0])
        fixtures.write_gz(src, data)
        src = src.parent.parent / "val.json.gz"
        mutate = None
    else:
        src = fixtures.goat_split(tmp_path / "in")
        content = next((src.parent / "content").glob("*.json.gz"))
        data = _json(content)
        mutate(data["episodes"][0])
        fixtures.write_gz(content, data)
        mutate = None
    if mutate is not None:
        data = _json(src)
        mutate(data["episodes"][0])
        fixtures.write_gz(src, data)
    with pytest.raises(NavmemError) as info:
        convert(src, tmp_path / "out", fmt, "navmem")
    message = str(info.value)
    assert field in message and "\n" not in message
    assert not (tmp_path / "out").exists()


def test_output_that_exists_is_refused_and_kept(tmp_path: Path) -> None:
    src = fixtures.rxr_dataset(tmp_path / "in")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "keep.txt").write_text("mine")
    with pytest.raises(NavmemError, match="already exists"):
        convert(src, tmp_path / "out", "vlnce-rxr", "navmem")
    assert (tmp_path / "out" / "keep.txt").read_text() == "mine"


def test_cli_converts_and_prints_one_line(tmp_path: Path) -> None:
    from navmem.cli.main import main

    src = fixtures.rxr_dataset(tmp_path / "in")
    assert main(["convert", str(src), str(tmp_path / "A"), "--from", "vlnce-rxr", "--to", "navmem"]) == 0
    with pytest.raises(SystemExit) as info:
        main(["convert", str(tmp_path / "A"), str(tmp_path / "B"), "--from", "navmem", "--to", "nope"])
    assert info.value.code == 2 and not (tmp_path / "B").exists()
