"""Export a navmem trajectory dataset to LeRobot's v3.0 layout (what LeRobot and InternNav users load).

Every episode with steps becomes a LeRobot episode: one row per step with ``observation.image`` (the
step's frame, PNG bytes as stored), ``observation.state`` (x, y, z, heading), ``action`` (the
discrete action, 0 stop / 1 forward / 2 left / 3 right), ``timestamp`` (step / fps), and the usual
``frame_index``, ``episode_index``, ``index`` and ``task_index``; the task is the episode's
instruction. Layout (LeRobot ``CODEBASE_VERSION = "v3.0"``)::

    OUT/meta/info.json                              codebase_version, fps, features, path templates, totals
    OUT/meta/tasks.parquet                          task (the index) -> task_index
    OUT/meta/episodes/chunk-000/file-000.parquet    per episode: length, tasks, its rows' data file and range
    OUT/meta/stats.json                             per numeric feature: min, max, mean, std, count
    OUT/data/chunk-000/file-000.parquet             the rows, many episodes per file
    OUT/README.md                                   a dataset card (``datasets.load_dataset(OUT)`` works)

Frames stay images inside the parquet rows (no video files: ``video_path`` is null), as LeRobot does
for image features.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from navmem.errors import NavmemError
from navmem.files import atomic_directory, atomic_write_json, atomic_write_text

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
CHUNK_SIZE = 1000  # files per chunk directory, LeRobot's default
FRAMES_PER_FILE = 20_000  # rows per data file (a few tens of MB of 128 px PNGs)
STATE_NAMES = ["x", "y", "z", "heading"]


def _features(height: int, width: int) -> dict[str, Any]:
    one = {"shape": [1], "names": None}
    return {
        "observation.image": {"dtype": "image", "shape": [height, width, 3], "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": [4], "names": STATE_NAMES},
        "action": {"dtype": "int64", "shape": [1], "names": ["stop_forward_left_right"]},
        "timestamp": {"dtype": "float32", **one}, "frame_index": {"dtype": "int64", **one},
        "episode_index": {"dtype": "int64", **one}, "index": {"dtype": "int64", **one},
        "task_index": {"dtype": "int64", **one},
    }


def _rows(root: Path, scene: str, instructions: dict[str, str], tasks: dict[str, int]) -> dict[str, list[Any]]:
    """One scene's steps joined to their PNG frames, grouped by episode in step order."""
    from navmem.data.store.layout import read_parquet, shard_dir

    steps = read_parquet(shard_dir(root, scene) / "steps.parquet").to_pylist()
    frames = read_parquet(shard_dir(root, scene) / "frames.parquet")
    png = {(e, int(i)): b for e, i, b in zip(frames.column("episode_id").to_pylist(),
                                                frames.column("frame_index").to_pylist(),
                                                frames.column("png").to_pylist())}
    out: dict[str, list[Any]] = {}
    for s in sorted(steps, key=lambda r: (r["episode_id"], r["step_index"])):
        key = (s["episode_id"], int(s["frame_index"]))
        if key not in png:
            raise NavmemError(f"{shard_dir(root, scene)}: step {s['step_index']} of {s['episode_id']} has no frame")
        out.setdefault(s["episode_id"], []).append(
            (png[key], [s["x"], s["y"], s["z"], s["heading"]], int(s["action"])))
        tasks.setdefault(instructions[s["episode_id"]], len(tasks))
    return out


def _stats(values: np.ndarray) -> dict[str, list[float]]:
    values = values.reshape(len(values), -1).astype(np.float64)
    return {"min": values.min(0).tolist(), "max": values.max(0).tolist(), "mean": values.mean(0).tolist(),
            "std": values.std(0).tolist(), "count": [int(len(values))]}


def _card(info: dict[str, Any]) -> str:
    lines = ["---", "configs:", "  - config_name: default", '    data_files: "data/*/*.parquet"', "dataset_info:",
             "  features:", "    - name: observation.image", "      dtype: image", "    - name: observation.state",
             "      sequence: float32", "    - name: action", "      dtype: int64"]
    for name in ("timestamp",):
        lines += [f"    - name: {name}", "      dtype: float32"]
    for name in ("frame_index", "episode_index", "index", "task_index"):
        lines += [f"    - name: {name}", "      dtype: int64"]
    lines += ["tags:", "  - LeRobot", "  - navmem", "---", "",
              f"A navmem trajectory dataset in LeRobot's {CODEBASE_VERSION} layout: {info['total_episodes']} "
              f"episodes, {info['total_frames']} frames, {info['total_tasks']} tasks at {info['fps']} fps.", ""]
    return "\n".join(lines)


def _write_tasks(tasks: dict[str, int], path: Path) -> None:
    """meta/tasks.parquet as LeRobot writes it: a pandas frame indexed by the task text, column task_index."""
    try:
        import pandas as pd
    except ImportError:  # without pandas: the same two columns, the text as a plain column
        pq.write_table(pa.table({"task_index": list(tasks.values()), "task": list(tasks)}), path)
        return
    frame = pd.DataFrame({"task_index": list(tasks.values())}, index=pd.Index(list(tasks), name="task"))
    frame.to_parquet(path)


def export_lerobot(dataset_root: Path, out: Path, fps: int = 10) -> dict[str, Any]:
    """Write the navmem dataset at `dataset_root` as a new LeRobot v3.0 dataset `out`; returns its info.json."""
    from navmem.data.store.dataset import open_dataset

    dataset = open_dataset(Path(dataset_root))
    if int(fps) < 1:
        raise NavmemError(f"fps must be >= 1, got {fps}")
    if Path(out).exists():
        raise NavmemError(f"{out} already exists; choose a new output")
    episodes = dataset.episodes.to_pylist()
    instructions = {e["episode_id"]: e["instruction"] for e in episodes}
    tasks: dict[str, int] = {}
    per_episode: dict[str, list[Any]] = {}
    for scene in dataset.scene_ids:
        per_episode.update(_rows(Path(dataset_root), scene, instructions, tasks))
    order = [e["episode_id"] for e in episodes if e["episode_id"] in per_episode]
    if not order:
        raise NavmemError(f"{dataset_root}: no episode has steps and frames; nothing to export")
    sizes = dataset.info.get("frames", {}).get("sizes_hw") or [[0, 0]]
    height, width = (int(v) for v in sizes[0])
    columns: dict[str, list[Any]] = {k: [] for k in _features(height, width)}
    meta_rows = []
    for episode_index, eid in enumerate(order):
        start = len(columns["index"])
        for t, (png, state, action) in enumerate(per_episode[eid]):
            columns["observation.image"].append({"bytes": png, "path": None})
            columns["observation.state"].append([float(v) for v in state])
            columns["action"].append(action)
            columns["timestamp"].append(t / float(fps))
            columns["frame_index"].append(t)
            columns["episode_index"].append(episode_index)
            columns["index"].append(start + t)
            columns["task_index"].append(tasks[instructions[eid]])
        meta_rows.append({"episode_index": episode_index, "tasks": [instructions[eid]], "length": len(per_episode[eid]),
                          "dataset_from_index": start, "dataset_to_index": len(columns["index"]),
                          "navmem_episode_id": eid})
    schema = pa.schema([
        ("observation.image", pa.struct([("bytes", pa.binary()), ("path", pa.string())])),
        ("observation.state", pa.list_(pa.float32())), ("action", pa.int64()), ("timestamp", pa.float32()),
        ("frame_index", pa.int64()), ("episode_index", pa.int64()), ("index", pa.int64()), ("task_index", pa.int64()),
    ])
    total = len(columns["index"])
    info = {"codebase_version": CODEBASE_VERSION, "robot_type": "navmem-embedded-agent", "total_episodes": len(order),
            "total_frames": total, "total_tasks": len(tasks), "chunks_size": CHUNK_SIZE, "fps": int(fps),
            "data_files_size_in_mb": 100, "video_files_size_in_mb": 500, "splits": {"train": f"0:{len(order)}"},
            "data_path": DATA_PATH, "video_path": None, "features": _features(height, width)}
    with atomic_directory(Path(out)) as tmp:
        for file_index, lo in enumerate(range(0, total, FRAMES_PER_FILE)):
            chunk = {k: v[lo:lo + FRAMES_PER_FILE] for k, v in columns.items()}
            path = tmp / DATA_PATH.format(chunk_index=file_index // CHUNK_SIZE, file_index=file_index % CHUNK_SIZE)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.table(chunk, schema=schema), path)
        for row in meta_rows:
            file_index = row["dataset_from_index"] // FRAMES_PER_FILE
            row.update({"data/chunk_index": file_index // CHUNK_SIZE, "data/file_index": file_index % CHUNK_SIZE,
                        "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        path = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(meta_rows), path)
        _write_tasks(tasks, tmp / "meta" / "tasks.parquet")
        stats = {k: _stats(np.asarray(columns[k], dtype=np.float64)) for k in
                 ("observation.state", "action", "timestamp", "frame_index", "episode_index", "index", "task_index")}
        atomic_write_json(tmp / "meta" / "stats.json", stats)
        atomic_write_text(tmp / "README.md", _card(info))
        atomic_write_json(tmp / "meta" / "info.json", info)
    return info
