"""Reading a finished dataset: `open_dataset` checks the manifest; `Dataset` serves its tables and frames."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from navmem.data.store.layout import (
    FORMAT_NAME,
    FORMAT_VERSION,
    concat_tables,
    info_path,
    parquet_errors,
    read_json,
    read_parquet,
    shard_dir,
)
from navmem.data.store.shard import TABLE_SCHEMAS
from navmem.errors import NavmemError
from navmem.files import decode_png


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
            self._tables[table] = concat_tables(parts, TABLE_SCHEMAS[table])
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

    def _frames_file(self, scene: str, table: str = "frames") -> pq.ParquetFile:
        if os.getpid() != self._pid:  # forked (a DataLoader worker): do not share open handles
            self._files.clear()
            self._pid = os.getpid()
        key = scene if table == "frames" else f"{table}:{scene}"
        if key not in self._files:
            path = shard_dir(self.root, scene) / f"{table}.parquet"
            if not path.is_file():
                raise NavmemError(f"{path}: {table} file missing (the dataset was modified, or has no {table})")
            with parquet_errors(path):
                self._files[key] = pq.ParquetFile(path)
        return self._files[key]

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

    def labels(self, episode_id: str, indices: list[int] | np.ndarray | range) -> tuple[np.ndarray, np.ndarray]:
        """The dense labels of frames `indices` of one episode: category (N, H, W) uint8 and depth
        (N, H, W) float32 metres (`navmem.data.store.labels`); NavmemError for a dataset without them."""
        from navmem.data.store.labels import decode_label_png, mm_to_depth

        scene = self._scene_of(episode_id)
        path = shard_dir(self.root, scene) / "labels.parquet"
        where = self._index_of(scene).get(episode_id, {})  # labels are grouped exactly as the frames
        pf = self._frames_file(scene, "labels")
        groups: dict[int, pa.Table] = {}
        categories, depths = [], []
        for i in (int(i) for i in indices):
            if i not in where:
                raise NavmemError(f"{path}: episode {episode_id!r} has no frame {i} (it keeps {len(where)} frames)")
            rg, row = where[i]
            if rg not in groups:
                with parquet_errors(path):
                    groups[rg] = pf.read_row_group(rg)
            part = groups[rg]
            if part.column("episode_id")[row].as_py() != episode_id or part.column("frame_index")[row].as_py() != i:
                raise NavmemError(f"{path}: row {row} of row group {rg} is not the labels of frame {i} of "
                                  f"episode {episode_id!r} (the dataset was modified)")
            what = f"{path} episode {episode_id!r} frame {i}"
            categories.append(decode_label_png(part.column("category_png")[row].as_py(), np.uint8, what))
            depths.append(mm_to_depth(decode_label_png(part.column("depth_png")[row].as_py(), np.uint16, what)))
        if not categories:
            return np.zeros((0, 0, 0), np.uint8), np.zeros((0, 0, 0), np.float32)
        return np.stack(categories), np.stack(depths)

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
