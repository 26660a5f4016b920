"""The navmem dataset store: one on-disk format for every data pipeline, its shard writer and its reader.

Layout of a dataset directory ``ROOT`` (format version 1)::

    ROOT/
      meta/info.json              the manifest, written LAST: its presence means the dataset is complete
      meta/episodes.parquet       every episode row, shards concatenated in house-seed order
      meta/generation.json        what is being generated (pipeline, config, sim config, house seeds);
                                  written FIRST, so a resumed run can check it continues the same job
      data/shard-00003/           one directory per house (house seed, 5 digits)
        episodes.parquet          that house's episode rows
        steps.parquet             that house's step rows
        samples.parquet           that house's sample rows
        frames.parquet            PNG frames: episode_id, frame_index, png (bytes); one row group per
                                  episode chunk of at most FRAMES_PER_ROW_GROUP frames
        shard.json                counts and rejections per reason, written last inside the shard
      data/.tmp-shard-00003.<pid> a shard being written (deleted by the next run)

Column names and types are the ``*_SCHEMA`` constants below (they follow `navmem.data.shard`);
``info.json`` repeats them, with the counts, the rejection totals, the frame encoding and the full
generating config. ``info.json`` holds no timestamps or timings, so a killed-and-resumed run and an
uninterrupted one produce identical datasets, manifest included.

Why one directory per house rather than ``data/samples/…`` and ``data/steps/…``: a shard becomes
visible with one atomic ``rename`` of its temporary directory, so a rerun skips every directory that
exists and redoes a half-written shard from scratch; with the tables spread over several directories
there is no single step that makes a house complete. HF ``datasets`` reads the tables by glob
(``data/*/samples.parquet``).

Why PNG bytes inside a per-house parquet file. ``benchmarks/bench_frames.py`` (400 frames of 128x128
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

import io
import json
import os
import shutil
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from navmem.data.shard import EPISODE_COLUMNS, SAMPLE_COLUMNS, STEP_COLUMNS, Shard
from navmem.errors import NavmemError

FORMAT_NAME = "navmem-dataset"
FORMAT_VERSION = 1
FRAMES_PER_ROW_GROUP = 32  # a random frame read costs at most this many PNGs of I/O
PNG_COMPRESS_LEVEL = 6

EPISODE_SCHEMA = pa.schema([
    ("episode_id", pa.string()), ("scene_id", pa.string()),
    ("split", pa.string()), ("pipeline", pa.string()), ("instruction", pa.string()),
    ("num_steps", pa.int64()), ("info_json", pa.string()),
])
STEP_SCHEMA = pa.schema([
    ("episode_id", pa.string()), ("step_index", pa.int64()), ("x", pa.float64()), ("y", pa.float64()),
    ("z", pa.float64()), ("heading", pa.float64()), ("action", pa.int64()), ("frame_index", pa.int64()),
])
SAMPLE_SCHEMA = pa.schema([
    ("sample_id", pa.string()), ("episode_id", pa.string()), ("pipeline", pa.string()),
    ("instruction", pa.string()), ("goal_kind", pa.string()), ("goal_category", pa.string()),
    ("answer", pa.string()), ("answer_kind", pa.string()), ("answer_x", pa.float64()),
    ("answer_y", pa.float64()), ("memory_frames", pa.list_(pa.int64())), ("target_action", pa.int64()),
    ("goal_image_frame", pa.int64()), ("extra_json", pa.string()),
])
FRAME_SCHEMA = pa.schema([("episode_id", pa.string()), ("frame_index", pa.int64()), ("png", pa.binary())])
TABLE_SCHEMAS: dict[str, pa.Schema] = {
    "episodes": EPISODE_SCHEMA, "steps": STEP_SCHEMA, "samples": SAMPLE_SCHEMA, "frames": FRAME_SCHEMA,
}
assert tuple(EPISODE_SCHEMA.names) == EPISODE_COLUMNS
assert tuple(STEP_SCHEMA.names) == STEP_COLUMNS
assert tuple(SAMPLE_SCHEMA.names) == SAMPLE_COLUMNS


# ----------------------------------------------------------------------------- paths
def shard_name(house_seed: int) -> str:
    """The directory name of one house's shard."""
    return f"shard-{int(house_seed):05d}"


def shard_dir(root: str | Path, house_seed: int) -> Path:
    """Where one house's finished shard lives."""
    return Path(root) / "data" / shard_name(house_seed)


def info_path(root: str | Path) -> Path:
    """The manifest; it exists only once the dataset is complete."""
    return Path(root) / "meta" / "info.json"


# ----------------------------------------------------------------------------- small file helpers
def write_json_atomic(path: Path, payload: dict) -> None:
    """Write JSON through a temporary name and rename, so readers never see half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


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


def encode_png(frame: np.ndarray) -> bytes:
    """Lossless, deterministic PNG bytes of one (H, W, 3) uint8 frame."""
    buf = io.BytesIO()
    Image.fromarray(frame, mode="RGB").save(buf, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return buf.getvalue()


def decode_png(data: bytes, where: str) -> np.ndarray:
    """An (H, W, 3) uint8 frame from PNG bytes; NavmemError naming `where` if they do not decode."""
    try:
        with Image.open(io.BytesIO(data)) as img:
            return np.asarray(img.convert("RGB"))
    except (OSError, ValueError) as exc:
        raise NavmemError(f"{where}: frame does not decode as PNG ({exc})") from None


# ----------------------------------------------------------------------------- writing one shard
def _table(rows: list[dict], schema: pa.Schema, what: str, house_seed: int) -> pa.Table:
    """Rows -> a typed table, rejecting rows whose keys differ from the contract's columns."""
    names = set(schema.names)
    for i, row in enumerate(rows):
        keys = set(row)
        if keys != names:
            missing, extra = sorted(names - keys), sorted(keys - names)
            raise NavmemError(f"house {house_seed}: {what} row {i} does not match the shard contract "
                              f"(missing {missing}, unexpected {extra}; extra fields go in *_json)")
    try:
        return pa.Table.from_pylist(rows, schema=schema)
    except (pa.ArrowException, TypeError, ValueError) as exc:
        raise NavmemError(f"house {house_seed}: {what} rows have a wrongly typed value ({exc})") from None


def _check_shard(shard: Shard) -> dict[str, int]:
    """Cross-table consistency of a shard: every reference points at a real episode and frame."""
    seed = shard.house_seed
    ids = [str(e["episode_id"]) for e in shard.episodes]
    if len(set(ids)) != len(ids):
        dup = sorted(k for k, v in Counter(ids).items() if v > 1)
        raise NavmemError(f"house {seed}: duplicate episode ids {dup[:5]}")
    n_frames = {eid: 0 for eid in ids}
    for eid, frames in shard.frames.items():
        if eid not in n_frames:
            raise NavmemError(f"house {seed}: frames for unknown episode {eid!r}")
        arr = np.asarray(frames)
        if arr.ndim != 4 or arr.shape[-1] != 3 or arr.dtype != np.uint8:
            raise NavmemError(f"house {seed}: frames of episode {eid!r} must be (N, H, W, 3) uint8, "
                              f"got {arr.shape} {arr.dtype}")
        n_frames[eid] = int(arr.shape[0])

    def check_frame(eid: str, index: int, what: str) -> None:
        if eid not in n_frames:
            raise NavmemError(f"house {seed}: {what} refers to unknown episode {eid!r}")
        if index != -1 and not 0 <= index < n_frames[eid]:
            raise NavmemError(f"house {seed}: {what} of episode {eid!r} refers to frame {index}, "
                              f"but the episode keeps {n_frames[eid]} frames")

    for s in shard.steps:
        check_frame(str(s["episode_id"]), int(s["frame_index"]), f"step {s['step_index']}")
    sample_ids = [str(s["sample_id"]) for s in shard.samples]
    if len(set(sample_ids)) != len(sample_ids):
        raise NavmemError(f"house {seed}: duplicate sample ids")
    for s in shard.samples:
        eid = str(s["episode_id"])
        for idx in s["memory_frames"]:
            check_frame(eid, int(idx), f"sample {s['sample_id']} memory frame")
        check_frame(eid, int(s["goal_image_frame"]), f"sample {s['sample_id']} goal image")
    return n_frames


def _write_frames(path: Path, shard: Shard) -> int:
    """PNG-encode every frame into one parquet file, a row group per chunk of an episode."""
    count = 0
    # The png column is already compressed; only the small columns are worth compressing again.
    # Min/max statistics of the png column would copy two PNGs per row group into the footer.
    with pq.ParquetWriter(path, FRAME_SCHEMA, compression={"episode_id": "zstd", "frame_index": "zstd",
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
    return count


def write_shard(root: str | Path, shard: Shard) -> dict:
    """Write one house's shard into ROOT/data atomically; returns its shard.json record.

    Everything goes into a temporary directory that is renamed into place once complete. When the
    shard already exists (another, orphaned, writer finished it first: generation is deterministic,
    so its content is the same), the new copy is discarded.
    """
    data = Path(root) / "data"
    data.mkdir(parents=True, exist_ok=True)
    final = shard_dir(root, shard.house_seed)
    n_frames = _check_shard(shard)
    tables = {
        "episodes": _table(shard.episodes, EPISODE_SCHEMA, "episode", shard.house_seed),
        "steps": _table(shard.steps, STEP_SCHEMA, "step", shard.house_seed),
        "samples": _table(shard.samples, SAMPLE_SCHEMA, "sample", shard.house_seed),
    }
    tmp = data / f".tmp-{shard_name(shard.house_seed)}.{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        for name, table in tables.items():
            pq.write_table(table, tmp / f"{name}.parquet", compression="zstd")
        frames_written = _write_frames(tmp / "frames.parquet", shard)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)  # never leave half a shard behind on a failure we see
        raise
    sizes = {tuple(np.asarray(f).shape[1:3]) for f in shard.frames.values() if len(f)}
    record = {
        "house_seed": int(shard.house_seed),
        "episodes": len(shard.episodes),
        "steps": len(shard.steps),
        "samples": len(shard.samples),
        "frames": frames_written,
        "frame_sizes": sorted([int(h), int(w)] for h, w in sizes),
        "frames_per_episode": {k: v for k, v in n_frames.items() if v},
        "rejected": dict(sorted((str(k), int(v)) for k, v in shard.rejected.items())),
    }
    write_json_atomic(tmp / "shard.json", record)
    try:
        os.rename(tmp, final)
    except OSError:
        if not (final / "shard.json").is_file():
            raise
        shutil.rmtree(tmp)
    return record


def read_shard_record(root: str | Path, house_seed: int) -> dict | None:
    """The shard.json of a finished shard, or None when the house is not (completely) written."""
    path = shard_dir(root, house_seed) / "shard.json"
    return read_json(path) if path.is_file() else None


def remove_stale_temporaries(root: str | Path) -> list[Path]:
    """Delete half-written shard directories left by a killed run; returns what was removed."""
    data, meta = Path(root) / "data", Path(root) / "meta"
    stale = sorted(data.glob(".tmp-shard-*")) if data.is_dir() else []
    stale += sorted(meta.glob(".*.tmp*")) if meta.is_dir() else []  # half-written manifest/episodes
    for path in stale:
        shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
    return stale


# ----------------------------------------------------------------------------- finalising
def _concat(tables: list[pa.Table], schema: pa.Schema) -> pa.Table:
    return pa.concat_tables(tables) if tables else schema.empty_table()


def finalise_dataset(root: str | Path, house_seeds: list[int], generation: dict) -> dict:
    """Write meta/episodes.parquet, then meta/info.json (last); returns the manifest.

    `generation` is the job description of meta/generation.json (pipeline, config, sim config, seeds).
    Every house in `house_seeds` must have a finished shard.
    """
    root = Path(root)
    records, episode_tables = [], []
    for seed in sorted(house_seeds):
        record = read_shard_record(root, seed)
        if record is None:
            raise NavmemError(f"{shard_dir(root, seed)}: shard of house {seed} is not finished; cannot finalise")
        records.append(record)
        episode_tables.append(read_parquet(shard_dir(root, seed) / "episodes.parquet"))
    episodes = _concat(episode_tables, EPISODE_SCHEMA)
    ids = episodes.column("episode_id").to_pylist()
    if len(set(ids)) != len(ids):
        dup = sorted(k for k, v in Counter(ids).items() if v > 1)
        raise NavmemError(f"{root}: episode ids repeat across houses, e.g. {dup[:5]}; ids must be unique "
                          "in the dataset")
    meta = root / "meta"
    meta.mkdir(parents=True, exist_ok=True)
    tmp = meta / f".episodes.parquet.tmp{os.getpid()}"
    pq.write_table(episodes, tmp, compression="zstd")
    os.replace(tmp, meta / "episodes.parquet")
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
        "counts": {"houses": len(records),
                   **{k: sum(r[k] for r in records) for k in ("episodes", "steps", "samples", "frames")}},
        "splits": dict(sorted(Counter(episodes.column("split").to_pylist()).items())),
        "rejected": dict(sorted(rejected.items())),
        "frames": {"encoding": "png", "container": "parquet", "frames_per_row_group": FRAMES_PER_ROW_GROUP,
                   "sizes_hw": [list(s) for s in sizes], "channels": 3, "dtype": "uint8"},
        "files": {"episodes": "meta/episodes.parquet",
                  **{t: f"data/shard-*/{t}.parquet" for t in ("steps", "samples", "frames")}},
        "schema": {name: {f.name: str(f.type) for f in schema} for name, schema in TABLE_SCHEMAS.items()},
    }
    write_json_atomic(info_path(root), info)
    return info


# ----------------------------------------------------------------------------- reading
class Dataset:
    """A finished dataset: the manifest, the tables (pyarrow, loaded on first use) and frame access."""

    def __init__(self, root: Path, info: dict) -> None:
        """Use `open_dataset`, which checks the manifest first."""
        self.root = root
        self.info = info
        self.house_seeds: list[int] = sorted(int(s) for s in info.get("house_seeds", []))
        self._tables: dict[str, pa.Table] = {}
        self._episode_house: dict[str, int] | None = None
        self._frame_index: dict[int, dict[str, dict[int, tuple[int, int]]]] = {}
        self._files: dict[int, pq.ParquetFile] = {}
        self._pid = os.getpid()

    def __repr__(self) -> str:
        counts = self.info.get("counts", {})
        return f"Dataset({str(self.root)!r}, pipeline={self.info.get('pipeline')!r}, counts={counts})"

    # tables ---------------------------------------------------------------
    def shard_files(self, table: str) -> list[Path]:
        """The per-house parquet files of `table` ("steps", "samples" or "frames"), in house order."""
        if table not in ("steps", "samples", "frames"):
            raise NavmemError(f"unknown shard table {table!r}; expected steps, samples or frames")
        return [shard_dir(self.root, s) / f"{table}.parquet" for s in self.house_seeds]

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
        """All sample rows, houses in seed order."""
        return self._sharded("samples")

    @property
    def steps(self) -> pa.Table:
        """All step rows, houses in seed order."""
        return self._sharded("steps")

    # frames ---------------------------------------------------------------
    def _house_of(self, episode_id: str) -> int:
        if self._episode_house is None:
            ep = self.episodes
            self._episode_house = dict(zip(ep.column("episode_id").to_pylist(),
                                           (int(h) for h in ep.column("house_seed").to_pylist())))
        try:
            return self._episode_house[episode_id]
        except KeyError:
            raise NavmemError(f"{self.root}: no episode {episode_id!r} in this dataset") from None

    def _frames_file(self, house: int) -> pq.ParquetFile:
        if os.getpid() != self._pid:  # forked (a DataLoader worker): do not share open handles
            self._files.clear()
            self._pid = os.getpid()
        if house not in self._files:
            path = shard_dir(self.root, house) / "frames.parquet"
            if not path.is_file():
                raise NavmemError(f"{path}: frames file missing (the dataset was modified)")
            with parquet_errors(path):
                self._files[house] = pq.ParquetFile(path)
        return self._files[house]

    def _index_of(self, house: int) -> dict[str, dict[int, tuple[int, int]]]:
        """episode -> frame index -> (row group, row within it), read once per house."""
        if house not in self._frame_index:
            pf = self._frames_file(house)
            path = shard_dir(self.root, house) / "frames.parquet"
            index: dict[str, dict[int, tuple[int, int]]] = {}
            with parquet_errors(path):
                for rg in range(pf.num_row_groups):
                    part = pf.read_row_group(rg, columns=["episode_id", "frame_index"])
                    for row, (eid, fi) in enumerate(zip(part.column(0).to_pylist(), part.column(1).to_pylist())):
                        index.setdefault(eid, {})[int(fi)] = (rg, row)
            self._frame_index[house] = index
        return self._frame_index[house]

    def frames(self, episode_id: str, indices: list[int] | np.ndarray | range) -> np.ndarray:
        """Frames `indices` of one episode as an (N, H, W, 3) uint8 array, in the order asked."""
        house = self._house_of(episode_id)
        path = shard_dir(self.root, house) / "frames.parquet"
        where = self._index_of(house).get(episode_id, {})
        wanted = [int(i) for i in indices]
        by_group: dict[int, list[int]] = {}
        for i in wanted:
            if i not in where:
                raise NavmemError(f"{path}: episode {episode_id!r} has no frame {i} "
                                  f"(it keeps {len(where)} frames)")
            by_group.setdefault(where[i][0], []).append(i)
        decoded: dict[int, np.ndarray] = {}
        pf = self._frames_file(house)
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
