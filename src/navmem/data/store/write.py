"""Writing one scene's shard: encoded in memory where it is generated, written atomically by the driver, verified on resume."""

from __future__ import annotations

import hashlib
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from navmem.data.store.labels import check_labels, labels_bytes
from navmem.data.store.layout import FRAMES_PER_ROW_GROUP, OPTIONAL_TABLES, SHARD_TABLES, read_json, shard_dir, shard_name
from navmem.data.store.shard import EPISODE_SCHEMA, FRAME_SCHEMA, SAMPLE_SCHEMA, STEP_SCHEMA, Shard, check_shard, shard_table
from navmem.errors import NavmemError
from navmem.files import PNG_COMPRESS_LEVEL, atomic_write_bytes, atomic_write_json, encode_png, seal_directory


# ----------------------------------------------------------------------------- writing one shard
def _parquet_bytes(table: pa.Table) -> bytes:
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue().to_pybytes()


def _frames_bytes(shard: Shard) -> tuple[bytes, int]:
    """PNG-encode every frame into one parquet file, a row group per chunk of an episode."""
    count = 0
    sink = pa.BufferOutputStream()
    # The png column is already compressed; only the small columns are worth compressing again.
    # Min/max statistics of the png column would copy two PNGs per row group into the footer.
    with pq.ParquetWriter(sink, FRAME_SCHEMA, compression={"episode_id": "zstd", "frame_index": "zstd",
                                                           "png": "none"},
                          write_statistics=["episode_id", "frame_index"]) as writer:
        for episode in shard.episodes:
            eid = str(episode["episode_id"])
            frames = shard.frames.get(eid)
            if frames is None or len(frames) == 0:
                continue
            for start in range(0, len(frames), FRAMES_PER_ROW_GROUP):
                chunk = frames[start:start + FRAMES_PER_ROW_GROUP]
                writer.write_table(pa.table({
                    "episode_id": [eid] * len(chunk),
                    "frame_index": list(range(start, start + len(chunk))),
                    "png": [encode_png(np.ascontiguousarray(f)) for f in chunk],
                }, schema=FRAME_SCHEMA))
                count += len(chunk)
    return sink.getvalue().to_pybytes(), count


@dataclass(frozen=True)
class EncodedShard:
    """A shard as the bytes of its files and its shard.json record (what a worker sends the driver)."""

    scene_id: str
    files: dict[str, bytes]  # file name -> bytes
    record: dict


def encode_shard(shard: Shard) -> EncodedShard:
    """Check a shard and encode its tables (parquet) and frames (PNG in parquet) in memory."""
    n_frames = check_shard(shard)
    scene = shard.scene_id
    tables = {
        "episodes": shard_table(shard.episodes, EPISODE_SCHEMA, "episode", scene),
        "steps": shard_table(shard.steps, STEP_SCHEMA, "step", scene),
        "samples": shard_table(shard.samples, SAMPLE_SCHEMA, "sample", scene),
    }
    files = {f"{name}.parquet": _parquet_bytes(table) for name, table in tables.items()}
    files["frames.parquet"], frames_written = _frames_bytes(shard)
    rows = {name: table.num_rows for name, table in tables.items()}
    rows["frames"] = frames_written
    if shard.labels:  # optional: a shard without labels keeps the four files it always had
        shapes = {eid: tuple(np.asarray(f).shape[1:3]) for eid, f in shard.frames.items()}
        check_labels(scene, shard.labels, n_frames, shapes)
        order = [str(e["episode_id"]) for e in shard.episodes]
        files["labels.parquet"], rows["labels"] = labels_bytes(order, shard.labels, FRAMES_PER_ROW_GROUP,
                                                               PNG_COMPRESS_LEVEL)
    sizes = {tuple(np.asarray(f).shape[1:3]) for f in shard.frames.values() if len(f)}
    record = {
        "scene_id": scene,
        "episodes": len(shard.episodes),
        "steps": len(shard.steps),
        "samples": len(shard.samples),
        "frames": frames_written,
        "frame_sizes": sorted([int(h), int(w)] for h, w in sizes),
        "frames_per_episode": {k: v for k, v in n_frames.items() if v},
        "rejected": dict(sorted((str(k), int(v)) for k, v in shard.rejected.items())),
        "files": {name: {"rows": rows[name.removesuffix(".parquet")],
                         "sha256": hashlib.sha256(data).hexdigest()} for name, data in sorted(files.items())},
    }
    return EncodedShard(scene, files, record)


def write_encoded_shard(root: str | Path, encoded: EncodedShard) -> dict:
    """Write an encoded shard into ROOT/data atomically (temporary directory, then rename); its record.

    A damaged copy already there (see `verify_shard`) is replaced; a sound one (an orphaned
    writer finished first: generation is deterministic, so the content is the same) is kept.
    """
    data = Path(root) / "data"
    final = shard_dir(root, encoded.scene_id)
    tmp = data / f".tmp-{shard_name(encoded.scene_id)}.{os.getpid()}"
    try:
        data.mkdir(parents=True, exist_ok=True)
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        for name, payload in encoded.files.items():
            atomic_write_bytes(tmp / name, payload)
        atomic_write_json(tmp / "shard.json", encoded.record)
        if final.exists() and verify_shard(root, encoded.scene_id) is not None:
            shutil.rmtree(final)
        try:
            seal_directory(tmp, final)  # never replaces: a copy there now is another writer's
        except (OSError, NavmemError):
            if verify_shard(root, encoded.scene_id) is not None:
                raise
            shutil.rmtree(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)  # never leave half a shard behind on a failure we see
        raise
    return encoded.record


def write_shard(root: str | Path, shard: Shard) -> dict:
    """Encode and write one scene's shard into ROOT/data atomically; returns its shard.json record."""
    return write_encoded_shard(root, encode_shard(shard))


def read_shard_record(root: str | Path, scene_id: str) -> dict | None:
    """The shard.json of a finished shard, or None when the scene is not (completely) written."""
    path = shard_dir(root, scene_id) / "shard.json"
    return read_json(path) if path.is_file() else None


def verify_shard(root: str | Path, scene_id: str) -> str | None:
    """None when the finished shard of `scene_id` matches its shard.json, else what is wrong.

    Every file must exist with the sha256 and (parquet) row count its record gives: a deleted,
    emptied, truncated or altered file is found, so a resumed run never keeps a damaged shard.
    """
    folder = shard_dir(root, scene_id)
    path = folder / "shard.json"
    if not path.is_file():
        return f"{path} is missing"
    try:
        record = read_json(path)
    except NavmemError as exc:
        return str(exc)
    files = record.get("files")
    if record.get("scene_id") != scene_id or not isinstance(files, dict):
        return f"{path} is not the record of scene {scene_id}"
    required = sorted(f"{t}.parquet" for t in SHARD_TABLES)
    if sorted(set(files) - {f"{t}.parquet" for t in OPTIONAL_TABLES}) != required:
        return f"{path} lists files {sorted(files)}"
    for name, want in sorted(files.items()):
        file = folder / name
        if not file.is_file():
            return f"{file} is missing"
        digest = hashlib.sha256(file.read_bytes()).hexdigest()
        if not isinstance(want, dict) or digest != want.get("sha256"):
            return f"{file} differs from its record (sha256 {digest[:12]}…, recorded {str(want.get('sha256'))[:12]}…)"
        try:
            rows = pq.ParquetFile(file).metadata.num_rows
        except (pa.ArrowException, OSError) as exc:
            return f"{file} is not a readable parquet file ({exc})"
        if rows != want.get("rows"):
            return f"{file} has {rows} rows, its record says {want.get('rows')}"
    return None


def remove_stale_temporaries(root: str | Path) -> list[Path]:
    """Delete half-written shard directories and files left by a killed run; returns what was removed."""
    data, meta = Path(root) / "data", Path(root) / "meta"
    stale = sorted(data.glob(".tmp-shard-*")) if data.is_dir() else []
    for folder in (data, meta):
        stale += sorted(folder.glob(".*.tmp")) if folder.is_dir() else []  # from files.atomic_target
    for path in stale:
        shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
    return stale
