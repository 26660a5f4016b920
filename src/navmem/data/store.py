"""The navmem dataset store: one on-disk format for every data pipeline, its shard writer and its reader.

Layout of a dataset directory ``ROOT`` (format version 1)::

    ROOT/
      meta/info.json              the manifest, written LAST: its presence means the dataset is complete
      meta/episodes.parquet       every episode row, shards concatenated in scene-id order
      meta/generation.json        what is being generated (pipeline, config, sim config, scene ids);
                                  written FIRST, so a resumed run can check it continues the same job
      data/shard-house_00003/     one directory per scene, named by its scene id
        episodes.parquet          that scene's episode rows
        steps.parquet             that scene's step rows
        samples.parquet           that scene's sample rows
        frames.parquet            PNG frames: episode_id, frame_index, png (bytes); one row group per
                                  episode chunk of at most FRAMES_PER_ROW_GROUP frames
        shard.json                counts, rejections per reason, and each file's row count and
                                  sha256, written last inside the shard (`verify_shard` checks them)
      data/.tmp-shard-house_00003.<pid>  a shard being written (deleted by the next run)

Column names and types are the ``*_SCHEMA`` constants of `navmem.data.shard`;
``info.json`` repeats them, with the counts, the rejection totals, the frame encoding and the full
generating config. ``info.json`` holds no timestamps or timings, so a killed-and-resumed run and an
uninterrupted one produce identical datasets, manifest included.

Shards are encoded (`encode_shard`: parquet and PNG bytes in memory) where they are generated and
written (`write_encoded_shard`) by the driver, so generation workers, local or on a Ray cluster,
need no shared filesystem and only one process writes the dataset.

Why one directory per scene rather than ``data/samples/…`` and ``data/steps/…``: a shard becomes
visible with one atomic ``rename`` of its temporary directory, so a rerun skips every directory that
exists and redoes a half-written shard from scratch; with the tables spread over several directories
there is no single step that makes a house complete. HF ``datasets`` reads the tables by glob
(``data/*/samples.parquet``).

Why PNG bytes inside a per-house parquet file. ``navmem bench frames`` (400 frames of 128x128
follower walks in houses 0-1, 2 shared CPU cores) measured, per frame:

    option              bytes  on disk  random read  max error
    store (PNG/parquet)  1435    1454     0.30 ms       0
    PNG file per frame   1424    4096     0.20 ms       0      (one 4 KiB block per file)
    JPEG q90 per frame   3045    4311     0.22 ms     101
    mp4 x264 crf 23       568     568     5.2 ms      118      (keyframe every 32 frames)
    mp4 x264rgb lossless 1370    1370     2.5 ms        0

PNG is lossless, so training sees exactly the rendered pixels, and deterministic, so a resumed run
is byte-identical (mp4 is too, but only with one encoder thread). Lossy mp4 is 2.5x smaller, but
its errors reach 118 grey levels on the flat-shaded renders, and a random frame costs a seek to the
keyframe and decoding forward (10-25x a PNG); the loaders read arbitrary memory frames, so random
access matters. A file per frame spends a 4 KiB block and a directory entry on a 1.4 KB frame
(millions of files at scale); packing the same PNG bytes into one parquet file per house keeps
disk use at the PNG size, five files per house, and a random frame at one row-group read.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from navmem.data.shard import (
    EPISODE_SCHEMA,
    FRAME_SCHEMA,
    SAMPLE_SCHEMA,
    STEP_SCHEMA,
    TABLE_SCHEMAS,
    Shard,
    check_scene_id,
    check_shard,
    shard_table,
)
from navmem.errors import NavmemError
from navmem.files import atomic_target, atomic_write_bytes, atomic_write_json, atomic_write_text, decode_png, encode_png, seal_directory

FORMAT_NAME = "navmem-dataset"
FORMAT_VERSION = 2  # 2: shards named and keyed by scene id (no house_seed column), file hashes in shard.json
FRAMES_PER_ROW_GROUP = 32  # a random frame read costs at most this many PNGs of I/O
SHARD_TABLES = ("episodes", "steps", "samples", "frames")



# ----------------------------------------------------------------------------- paths
def shard_name(scene_id: str) -> str:
    """The directory name of one scene's shard."""
    return f"shard-{check_scene_id(scene_id)}"


def shard_dir(root: str | Path, scene_id: str) -> Path:
    """Where one scene's finished shard lives."""
    return Path(root) / "data" / shard_name(scene_id)


def info_path(root: str | Path) -> Path:
    """The manifest; it exists only once the dataset is complete."""
    return Path(root) / "meta" / "info.json"


# ----------------------------------------------------------------------------- small file helpers
def read_json(path: Path) -> dict:
    """A JSON object from `path`; NavmemError naming the file when it is unreadable or not an object."""
    try:
        payload = json.loads(path.read_text())
    except FileNotFoundError:
        raise NavmemError(f"{path}: file not found") from None
    except (OSError, ValueError) as exc:
        raise NavmemError(f"{path}: not a readable JSON file ({exc})") from None
    if not isinstance(payload, dict):
        raise NavmemError(f"{path}: expected a JSON object, got {type(payload).__name__}")
    return payload


@contextmanager
def parquet_errors(path: Path) -> Iterator[None]:
    """Turn pyarrow's failures on a damaged file into a NavmemError naming it."""
    try:
        yield
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise NavmemError(f"{path}: corrupt parquet file ({exc})") from None


def read_parquet(path: Path, columns: list[str] | None = None) -> pa.Table:
    """A parquet table; NavmemError naming the file when it is missing or corrupt."""
    if not path.is_file():
        raise NavmemError(f"{path}: parquet file missing (the dataset is incomplete or was modified)")
    with parquet_errors(path):
        return pq.read_table(path, columns=columns)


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
    if sorted(files) != sorted(f"{t}.parquet" for t in SHARD_TABLES):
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


# ----------------------------------------------------------------------------- finalising
def _concat(tables: list[pa.Table], schema: pa.Schema) -> pa.Table:
    return pa.concat_tables(tables) if tables else schema.empty_table()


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
    episodes = _concat(episode_tables, EPISODE_SCHEMA)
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
    from navmem.data.card import dataset_card

    atomic_write_text(root / "README.md", dataset_card(info))  # before the manifest, which marks the end
    atomic_write_json(info_path(root), info)
    return info


# ----------------------------------------------------------------------------- reading
class Dataset:
    """A finished dataset: the manifest, the tables (pyarrow, loaded on first use) and frame access."""

    def __init__(self, root: Path, info: dict) -> None:
        """Use `open_dataset`, which checks the manifest first."""
        self.root = root
        self.info = info
        self.scene_ids: list[str] = sorted(str(s) for s in info.get("scene_ids", []))
        self._tables: dict[str, pa.Table] = {}
        self._episode_scene: dict[str, str] | None = None
        self._frame_index: dict[str, dict[str, dict[int, tuple[int, int]]]] = {}
        self._files: dict[str, pq.ParquetFile] = {}
        self._pid = os.getpid()

    def __repr__(self) -> str:
        counts = self.info.get("counts", {})
        return f"Dataset({str(self.root)!r}, pipeline={self.info.get('pipeline')!r}, counts={counts})"

    # tables ---------------------------------------------------------------
    def shard_files(self, table: str) -> list[Path]:
        """The per-scene parquet files of `table` ("steps", "samples" or "frames"), in scene order."""
        if table not in ("steps", "samples", "frames"):
            raise NavmemError(f"unknown shard table {table!r}; expected steps, samples or frames")
        return [shard_dir(self.root, s) / f"{table}.parquet" for s in self.scene_ids]

    def _sharded(self, table: str) -> pa.Table:
        if table not in self._tables:
            parts = [read_parquet(p) for p in self.shard_files(table)]
            self._tables[table] = _concat(parts, TABLE_SCHEMAS[table])
        return self._tables[table]

    @property
    def episodes(self) -> pa.Table:
        """All episode rows (meta/episodes.parquet)."""
        if "episodes" not in self._tables:
            self._tables["episodes"] = read_parquet(self.root / "meta" / "episodes.parquet")
        return self._tables["episodes"]

    @property
    def samples(self) -> pa.Table:
        """All sample rows, scenes in id order."""
        return self._sharded("samples")

    @property
    def steps(self) -> pa.Table:
        """All step rows, scenes in id order."""
        return self._sharded("steps")

    # frames ---------------------------------------------------------------
    def _scene_of(self, episode_id: str) -> str:
        if self._episode_scene is None:
            ep = self.episodes
            self._episode_scene = dict(zip(ep.column("episode_id").to_pylist(), ep.column("scene_id").to_pylist()))
        try:
            return self._episode_scene[episode_id]
        except KeyError:
            raise NavmemError(f"{self.root}: no episode {episode_id!r} in this dataset") from None

    def _frames_file(self, scene: str) -> pq.ParquetFile:
        if os.getpid() != self._pid:  # forked (a DataLoader worker): do not share open handles
            self._files.clear()
            self._pid = os.getpid()
        if scene not in self._files:
            path = shard_dir(self.root, scene) / "frames.parquet"
            if not path.is_file():
                raise NavmemError(f"{path}: frames file missing (the dataset was modified)")
            with parquet_errors(path):
                self._files[scene] = pq.ParquetFile(path)
        return self._files[scene]

    def _index_of(self, scene: str) -> dict[str, dict[int, tuple[int, int]]]:
        """episode -> frame index -> (row group, row within it), read once per scene."""
        if scene not in self._frame_index:
            pf = self._frames_file(scene)
            path = shard_dir(self.root, scene) / "frames.parquet"
            index: dict[str, dict[int, tuple[int, int]]] = {}
            with parquet_errors(path):
                for rg in range(pf.num_row_groups):
                    part = pf.read_row_group(rg, columns=["episode_id", "frame_index"])
                    for row, (eid, fi) in enumerate(zip(part.column(0).to_pylist(), part.column(1).to_pylist())):
                        index.setdefault(eid, {})[int(fi)] = (rg, row)
            self._frame_index[scene] = index
        return self._frame_index[scene]

    def frames(self, episode_id: str, indices: list[int] | np.ndarray | range) -> np.ndarray:
        """Frames `indices` of one episode as an (N, H, W, 3) uint8 array, in the order asked."""
        scene = self._scene_of(episode_id)
        path = shard_dir(self.root, scene) / "frames.parquet"
        where = self._index_of(scene).get(episode_id, {})
        wanted = [int(i) for i in indices]
        by_group: dict[int, list[int]] = {}
        for i in wanted:
            if i not in where:
                raise NavmemError(f"{path}: episode {episode_id!r} has no frame {i} "
                                  f"(it keeps {len(where)} frames)")
            by_group.setdefault(where[i][0], []).append(i)
        decoded: dict[int, np.ndarray] = {}
        pf = self._frames_file(scene)
        for rg, members in by_group.items():
            with parquet_errors(path):
                column = pf.read_row_group(rg, columns=["png"]).column(0)
            for i in members:
                if i not in decoded:
                    decoded[i] = decode_png(column[where[i][1]].as_py(), f"{path} episode {episode_id!r} frame {i}")
        if not wanted:
            h, w = (self.info["frames"]["sizes_hw"] or [[0, 0]])[0]
            return np.zeros((0, h, w, 3), np.uint8)
        return np.stack([decoded[i] for i in wanted])

    def frame(self, episode_id: str, index: int) -> np.ndarray:
        """One (H, W, 3) uint8 frame."""
        return self.frames(episode_id, [index])[0]


def open_dataset(root: str | Path) -> Dataset:
    """Open a finished dataset; NavmemError naming the file when it is incomplete or of another version."""
    root = Path(root)
    if not root.is_dir():
        raise NavmemError(f"{root}: no such dataset directory")
    path = info_path(root)
    if not path.is_file():
        raise NavmemError(f"{path}: missing, so the dataset is incomplete (generation did not finish); "
                          "rerun the same `navmem generate` command to resume it")
    info = read_json(path)
    if info.get("format") != FORMAT_NAME:
        raise NavmemError(f"{path}: not a navmem dataset manifest (format {info.get('format')!r}, "
                          f"expected {FORMAT_NAME!r})")
    version = info.get("format_version")
    if version != FORMAT_VERSION:
        raise NavmemError(f"{path}: unknown format version {version!r}; this navmem reads version {FORMAT_VERSION}")
    return Dataset(root, info)
