"""LeRobot v3.0 export of a VLMB dataset: the published info.json keys, the layout, and loading with `datasets`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from navmem.errors import NavmemError

# keys of LeRobot's meta/info.json (lerobot/datasets/utils.py, CODEBASE_VERSION "v3.0")
INFO_KEYS = {"codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
             "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits", "data_path", "video_path",
             "features"}
DEFAULT_FEATURES = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


@pytest.fixture(scope="module")
def vlmb_dataset(tmp_path_factory) -> Path:
    from navmem.cli.main import main

    root = tmp_path_factory.mktemp("vlmb") / "data"
    assert main(["generate", "vlmb", "--houses", "3:4", "--out", str(root), "--workers", "1"]) == 0
    return root


def test_export_has_lerobots_layout_and_loads_with_datasets(vlmb_dataset: Path, tmp_path: Path, monkeypatch) -> None:
    from navmem.cli.main import main
    from navmem.data.store.dataset import open_dataset

    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    datasets = pytest.importorskip("datasets")
    out = tmp_path / "le"
    assert main(["convert", str(vlmb_dataset), str(out), "--from", "navmem", "--to", "lerobot"]) == 0
    info = json.loads((out / "meta" / "info.json").read_text())
    assert INFO_KEYS <= set(info) and info["codebase_version"] == "v3.0"
    assert DEFAULT_FEATURES | {"observation.image", "observation.state", "action"} == set(info["features"])
    source = open_dataset(vlmb_dataset)
    steps = source.steps.to_pylist()
    assert info["total_frames"] == len(steps)
    data_file = out / info["data_path"].format(chunk_index=0, file_index=0)
    assert data_file.is_file() and (out / "meta" / "tasks.parquet").is_file() and (out / "meta" / "stats.json").is_file()
    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert sum(e["length"] for e in episodes) == info["total_frames"] and len(episodes) == info["total_episodes"]
    assert [e["dataset_from_index"] for e in episodes][0] == 0
    assert all(a["dataset_to_index"] == b["dataset_from_index"] for a, b in zip(episodes, episodes[1:]))
    rows = datasets.load_dataset(str(out), split="train", cache_dir=str(tmp_path / "hf"))
    assert rows.num_rows == len(steps) and isinstance(rows.features["observation.image"], datasets.Image)
    first = episodes[1]
    row = rows[first["dataset_from_index"] + 2]
    expected = source.frame(first["navmem_episode_id"], 2)
    assert np.array_equal(np.asarray(row["observation.image"].convert("RGB")), expected)
    step = next(s for s in steps if s["episode_id"] == first["navmem_episode_id"] and s["step_index"] == 2)
    assert row["action"] == step["action"] and row["frame_index"] == 2
    assert row["observation.state"] == pytest.approx([step["x"], step["y"], step["z"], step["heading"]], abs=1e-5)
    assert row["timestamp"] == pytest.approx(0.2)


def test_export_refuses_an_existing_output_and_a_non_dataset(vlmb_dataset: Path, tmp_path: Path) -> None:
    from navmem.interop.lerobot import export_lerobot

    (tmp_path / "taken").mkdir()
    with pytest.raises(NavmemError, match="already exists"):
        export_lerobot(vlmb_dataset, tmp_path / "taken")
    with pytest.raises(NavmemError):
        export_lerobot(tmp_path / "taken", tmp_path / "new")
    assert not (tmp_path / "new").exists()
