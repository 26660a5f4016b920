"""Finalising a dataset: meta/episodes.parquet, the dataset card, then the manifest meta/info.json, last."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pyarrow.parquet as pq

from navmem.data.store.layout import (
    FORMAT_NAME,
    FORMAT_VERSION,
    FRAMES_PER_ROW_GROUP,
    concat_tables,
    info_path,
    read_parquet,
    shard_dir,
)
from navmem.data.store.shard import EPISODE_SCHEMA, TABLE_SCHEMAS
from navmem.data.store.write import read_shard_record
from navmem.errors import NavmemError
from navmem.files import atomic_target, atomic_write_json, atomic_write_text


def finalise_dataset(root: str | Path, scene_ids: list[str], generation: dict) -> dict:
    """Write meta/episodes.parquet, then meta/info.json (last); returns the manifest.

    `generation` is the job description of meta/generation.json (pipeline, config, sim config, scene
    ids). Every scene in `scene_ids` must have a finished shard.
    """
    root = Path(root)
    records, episode_tables = [], []
    for scene in sorted(scene_ids):
        record = read_shard_record(root, scene)
        if record is None:
            raise NavmemError(f"{shard_dir(root, scene)}: shard of scene {scene} is not finished; cannot finalise")
        records.append(record)
        episode_tables.append(read_parquet(shard_dir(root, scene) / "episodes.parquet"))
    episodes = concat_tables(episode_tables, EPISODE_SCHEMA)
    ids = episodes.column("episode_id").to_pylist()
    if len(set(ids)) != len(ids):
        dup = sorted(k for k, v in Counter(ids).items() if v > 1)
        raise NavmemError(f"{root}: episode ids repeat across scenes, e.g. {dup[:5]}; ids must be unique "
                          "in the dataset")
    meta = root / "meta"
    with atomic_target(meta / "episodes.parquet") as tmp:
        pq.write_table(episodes, tmp, compression="zstd")
    rejected: Counter[str] = Counter()
    for r in records:
        rejected.update(r["rejected"])
    sizes = sorted({tuple(s) for r in records for s in r["frame_sizes"]})
    from navmem import __version__

    info = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "navmem_version": __version__,
        **generation,
        "counts": {"scenes": len(records),
                   **{k: sum(r[k] for r in records) for k in ("episodes", "steps", "samples", "frames")}},
        "splits": dict(sorted(Counter(episodes.column("split").to_pylist()).items())),
        "rejected": dict(sorted(rejected.items())),
        "frames": {"encoding": "png", "container": "parquet", "frames_per_row_group": FRAMES_PER_ROW_GROUP,
                   "sizes_hw": [list(s) for s in sizes], "channels": 3, "dtype": "uint8"},
        "files": {"episodes": "meta/episodes.parquet",
                  **{t: f"data/shard-*/{t}.parquet" for t in ("steps", "samples", "frames")}},
        "schema": {name: {f.name: str(f.type) for f in schema} for name, schema in TABLE_SCHEMAS.items()},
    }
    if any("labels.parquet" in r["files"] for r in records):  # only datasets with labels say so
        from navmem.data.store.labels import LABEL_SCHEMA

        info["labels"] = {"encoding": "png", "container": "parquet", "category": "uint8 greyscale",
                          "depth": "uint16 greyscale, millimetres",
                          "rows": sum(r["files"].get("labels.parquet", {}).get("rows", 0) for r in records)}
        info["files"]["labels"] = "data/shard-*/labels.parquet"
        info["schema"]["labels"] = {f.name: str(f.type) for f in LABEL_SCHEMA}
    from navmem.data.store.card import dataset_card

    atomic_write_text(root / "README.md", dataset_card(info))  # before the manifest, which marks the end
    atomic_write_json(info_path(root), info)
    return info
