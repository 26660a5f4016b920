"""The dataset store: shard round trip, manifest, frame access, clear errors, HF `datasets` loading."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from data_helpers import SHARD_DAMAGE, damage_shard

from navmem.data.store.layout import FORMAT_VERSION
from navmem.data.store.write import remove_stale_temporaries, verify_shard
from navmem.data.store.shard import SAMPLE_COLUMNS, Shard
from navmem.data.store.dataset import open_dataset
from navmem.data.store.layout import shard_dir
from navmem.data.store.manifest import finalise_dataset
from navmem.data.store.write import write_shard
from navmem.errors import NavmemError
from navmem.scene.house import scene_id_for_seed

GEN = {"pipeline": "test", "config": {"seed": 0}, "config_class": "t.C", "sim_config": {},
       "scene_ids": ["house_00004", "house_00007"]}


def S(seed: int) -> str:
    """The scene id of a house seed."""
    return scene_id_for_seed(seed)


def make_shard(house_seed: int, episodes: int = 2, frames: int = 40, size: int = 16) -> Shard:
    """A shard with random frames (40 > one row group of 32, so frames span row groups)."""
    rng = np.random.default_rng(house_seed)
    shard = Shard(scene_id=S(house_seed), rejected=Counter({"too small": house_seed, "not unique": 1}))
    for k in range(episodes):
        eid = f"ep-{house_seed}-{k}"
        shard.frames[eid] = rng.integers(0, 256, size=(frames, size, size, 3), dtype=np.uint8)
        shard.episodes.append(dict(episode_id=eid, scene_id=S(house_seed),
                                   split="train" if k == 0 else "val_unseen", pipeline="frontier",
                                   instruction="find a chair", num_steps=frames, info_json="{}"))
        for t in range(frames):
            shard.steps.append(dict(episode_id=eid, step_index=t, x=0.1 * t, y=0.0, z=-0.1 * t, heading=0.5,
                                    action=t % 4, frame_index=t))
        for t in (5, frames - 1):
            shard.samples.append(dict(
                sample_id=f"{eid}-{t}", episode_id=eid, pipeline="frontier", instruction="find a chair",
                goal_kind="category", goal_category="chair", answer="<coordinate>1.25, -3.50</coordinate>",
                answer_kind="frontier", answer_x=1.25, answer_y=-3.5, memory_frames=list(range(t + 1)),
                target_action=-1, goal_image_frame=-1, extra_json=json.dumps({"t": t})))
    # An action-only sample: no coordinate.
    last = dict(shard.samples[-1], sample_id=f"ep-{house_seed}-act", answer="", answer_kind="action",
                answer_x=None, answer_y=None, target_action=2)
    shard.samples.append(last)
    return shard


@pytest.fixture()
def dataset(tmp_path: Path) -> tuple[Path, dict[int, Shard]]:
    shards = {s: make_shard(s) for s in (7, 4)}
    for shard in shards.values():
        write_shard(tmp_path, shard)
    finalise_dataset(tmp_path, [S(7), S(4)], GEN)
    return tmp_path, shards


def test_round_trip_tables_frames_and_manifest(dataset: tuple[Path, dict[int, Shard]]) -> None:
    root, shards = dataset
    ds = open_dataset(root)
    # Houses in seed order, rows as written.
    assert ds.episodes.to_pylist() == shards[4].episodes + shards[7].episodes
    assert ds.steps.to_pylist() == shards[4].steps + shards[7].steps
    assert ds.samples.to_pylist() == shards[4].samples + shards[7].samples
    assert tuple(ds.samples.column_names) == SAMPLE_COLUMNS
    assert ds.samples.to_pylist()[-1]["answer_x"] is None
    frames = shards[7].frames["ep-7-1"]
    idx = [39, 0, 31, 32, 5, 5]  # across row groups, out of order, repeated
    np.testing.assert_array_equal(ds.frames("ep-7-1", idx), frames[idx])
    np.testing.assert_array_equal(ds.frame("ep-4-0", 33), shards[4].frames["ep-4-0"][33])
    assert ds.frames("ep-4-0", []).shape == (0, 16, 16, 3)
    info = ds.info
    assert info["format_version"] == FORMAT_VERSION and info["pipeline"] == "test"
    assert info["counts"] == {"scenes": 2, "episodes": 4, "steps": 160, "samples": 10, "frames": 160}
    assert info["rejected"] == {"too small": 11, "not unique": 2}
    assert info["splits"] == {"train": 2, "val_unseen": 2}
    assert info["frames"]["encoding"] == "png" and info["frames"]["sizes_hw"] == [[16, 16]]
    assert info["schema"]["samples"]["memory_frames"] == "list<item: int64>"


def test_frame_bytes_are_deterministic(tmp_path: Path) -> None:
    for name in ("a", "b"):
        write_shard(tmp_path / name, make_shard(3))
    for table in ("frames", "samples", "steps", "episodes"):
        a = pq.read_table(shard_dir(tmp_path / "a", S(3)) / f"{table}.parquet")
        b = pq.read_table(shard_dir(tmp_path / "b", S(3)) / f"{table}.parquet")
        assert a.equals(b)
    png = pq.read_table(shard_dir(tmp_path / "a", S(3)) / "frames.parquet").column("png")[0].as_py()
    assert png.startswith(b"\x89PNG")


def test_missing_manifest_means_incomplete(tmp_path: Path) -> None:
    write_shard(tmp_path, make_shard(1))
    with pytest.raises(NavmemError, match=r"meta/info.json: missing.*incomplete"):
        open_dataset(tmp_path)
    with pytest.raises(NavmemError, match="no such dataset"):
        open_dataset(tmp_path / "nowhere")


def test_unknown_format_version_names_the_manifest(dataset: tuple[Path, dict[int, Shard]]) -> None:
    root, _ = dataset
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    path.write_text(json.dumps({**info, "format_version": 99}))
    with pytest.raises(NavmemError, match=r"info.json: unknown format version 99"):
        open_dataset(root)
    path.write_text("{not json")
    with pytest.raises(NavmemError, match=r"info.json: not a readable JSON"):
        open_dataset(root)


def test_corrupt_parquet_names_the_file(dataset: tuple[Path, dict[int, Shard]]) -> None:
    root, _ = dataset
    samples = shard_dir(root, S(7)) / "samples.parquet"
    samples.write_bytes(samples.read_bytes()[:-40])  # truncated: the footer is gone
    with pytest.raises(NavmemError, match=r"shard-house_00007/samples.parquet: corrupt parquet"):
        open_dataset(root).samples
    frames = shard_dir(root, S(4)) / "frames.parquet"
    frames.write_bytes(b"garbage" * 100)
    with pytest.raises(NavmemError, match=r"shard-house_00004/frames.parquet: corrupt parquet"):
        open_dataset(root).frame("ep-4-0", 0)
    (shard_dir(root, S(4)) / "steps.parquet").unlink()
    with pytest.raises(NavmemError, match=r"shard-house_00004/steps.parquet: parquet file missing"):
        open_dataset(root).steps


def test_missing_frame_names_the_file(dataset: tuple[Path, dict[int, Shard]]) -> None:
    root, _ = dataset
    ds = open_dataset(root)
    with pytest.raises(NavmemError, match=r"shard-house_00007/frames.parquet: episode 'ep-7-0' has no frame 40"):
        ds.frames("ep-7-0", [3, 40])
    with pytest.raises(NavmemError, match="no episode 'ep-9-0'"):
        ds.frame("ep-9-0", 0)
    (shard_dir(root, S(7)) / "frames.parquet").unlink()
    with pytest.raises(NavmemError, match=r"shard-house_00007/frames.parquet: frames file missing"):
        open_dataset(root).frame("ep-7-0", 0)


def test_shard_contract_is_enforced(tmp_path: Path) -> None:
    shard = make_shard(2)
    shard.samples[0]["memory_frames"] = [0, 99]
    with pytest.raises(NavmemError, match="refers to frame 99"):
        write_shard(tmp_path, shard)
    shard = make_shard(2)
    shard.steps[0]["extra"] = 1
    with pytest.raises(NavmemError, match=r"unexpected \['extra'\]"):
        write_shard(tmp_path, shard)
    shard = make_shard(2)
    shard.samples[0]["answer_x"] = "far"
    with pytest.raises(NavmemError, match="wrongly typed"):
        write_shard(tmp_path, shard)
    assert not list((tmp_path / "data").glob("*"))  # nothing half-written was left behind
    with pytest.raises(NavmemError, match="shard of scene house_00002 is not finished"):
        finalise_dataset(tmp_path, [S(2)], GEN)


def test_duplicate_episode_ids_across_houses_are_refused(tmp_path: Path) -> None:
    a, b = make_shard(1), make_shard(2)
    for rows in (b.episodes,):
        for row in rows:
            row["episode_id"] = row["episode_id"].replace("ep-2", "ep-1")
    b.frames = {k.replace("ep-2", "ep-1"): v for k, v in b.frames.items()}
    b.steps = [dict(r, episode_id=r["episode_id"].replace("ep-2", "ep-1")) for r in b.steps]
    b.samples = [dict(r, episode_id=r["episode_id"].replace("ep-2", "ep-1"), sample_id="b" + r["sample_id"])
                 for r in b.samples]
    write_shard(tmp_path, a)
    write_shard(tmp_path, b)
    with pytest.raises(NavmemError, match="episode ids repeat"):
        finalise_dataset(tmp_path, [S(1), S(2)], GEN)


def test_stale_temporaries_are_removed_and_existing_shards_kept(tmp_path: Path) -> None:
    first = write_shard(tmp_path, make_shard(5))
    stale = tmp_path / "data" / ".tmp-shard-house_00006.123"
    stale.mkdir()
    (stale / "steps.parquet").write_bytes(b"half")
    assert remove_stale_temporaries(tmp_path) == [stale] and not stale.exists()
    # A second writer of a finished shard (an orphan) keeps the existing copy.
    assert write_shard(tmp_path, make_shard(5)) == first
    assert [p.name for p in (tmp_path / "data").iterdir()] == ["shard-house_00005"]


def test_tables_load_with_hf_datasets(dataset: tuple[Path, dict[int, Shard]], tmp_path_factory, monkeypatch) -> None:
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    datasets = pytest.importorskip("datasets")
    root, shards = dataset
    cache = str(tmp_path_factory.mktemp("hfcache"))
    samples = datasets.load_dataset("parquet", data_files=str(root / "data" / "*" / "samples.parquet"),
                                    split="train", cache_dir=cache)
    assert samples.num_rows == 10
    assert sorted(samples["sample_id"]) == sorted(s["sample_id"] for sh in shards.values() for s in sh.samples)
    episodes = datasets.load_dataset("parquet", data_files=str(root / "meta" / "episodes.parquet"),
                                     split="train", cache_dir=cache)
    assert episodes["episode_id"] == ["ep-4-0", "ep-4-1", "ep-7-0", "ep-7-1"]


@pytest.mark.parametrize("damage", SHARD_DAMAGE)
def test_verify_shard_finds_every_kind_of_damage(tmp_path: Path, damage: str) -> None:
    record = write_shard(tmp_path, make_shard(3))
    assert verify_shard(tmp_path, S(3)) is None
    assert record["files"]["samples.parquet"]["rows"] == len(make_shard(3).samples)
    name = damage_shard(shard_dir(tmp_path, S(3)), damage)
    problem = verify_shard(tmp_path, S(3))
    assert problem is not None
    assert name in problem
    # A fresh write replaces the damaged copy instead of keeping it.
    write_shard(tmp_path, make_shard(3))
    assert verify_shard(tmp_path, S(3)) is None


@pytest.mark.parametrize("scene", ["../up", ".hidden", "a/b", "", "x" * 201], ids=["dotdot", "dot", "slash", "empty", "long"])
def test_scene_ids_that_cannot_name_a_directory_are_refused(tmp_path: Path, scene: str) -> None:
    shard = make_shard(1)
    shard.scene_id = scene
    with pytest.raises(NavmemError, match="cannot name a shard"):
        write_shard(tmp_path, shard)
    assert not (tmp_path / "data").exists() or not list((tmp_path / "data").iterdir())


def test_the_dataset_card_loads_every_table_by_name_and_decodes_frames(
        dataset: tuple[Path, dict[int, Shard]], tmp_path_factory, monkeypatch) -> None:
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    datasets = pytest.importorskip("datasets")
    root, shards = dataset
    assert (root / "README.md").read_text().startswith("---\nconfigs:")
    cache = str(tmp_path_factory.mktemp("hfcard"))
    samples = datasets.load_dataset(str(root), "samples", split="train", cache_dir=cache)
    assert sorted(samples["sample_id"]) == sorted(s["sample_id"] for sh in shards.values() for s in sh.samples)
    assert datasets.load_dataset(str(root), "episodes", split="train", cache_dir=cache).num_rows == 4
    steps = datasets.load_dataset(str(root), "steps", split="train", cache_dir=cache)
    assert steps.num_rows == sum(len(sh.steps) for sh in shards.values())
    frames = datasets.load_dataset(str(root), "frames", split="train", cache_dir=cache)
    assert isinstance(frames.features["png"], datasets.Image)
    row = frames[0]
    expected = open_dataset(root).frame(row["episode_id"], row["frame_index"])
    assert np.array_equal(np.asarray(row["png"].convert("RGB")), expected)
