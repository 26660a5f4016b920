"""Where a dataset keeps what (the layout of `navmem.data.store`), its format version, and the readers of its files."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from navmem.data.store.shard import check_scene_id
from navmem.errors import NavmemError

FORMAT_NAME = "navmem-dataset"
FORMAT_VERSION = 2  # 2: shards named and keyed by scene id (no house_seed column), file hashes in shard.json
FRAMES_PER_ROW_GROUP = 32  # a random frame read costs at most this many PNGs of I/O
SHARD_TABLES = ("episodes", "steps", "samples", "frames")
OPTIONAL_TABLES = ("labels",)  # written only by pipelines that give them (`navmem.data.store.labels`)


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


def concat_tables(tables: list[pa.Table], schema: pa.Schema) -> pa.Table:
    """Tables of one schema end to end; an empty table of `schema` for none."""
    return pa.concat_tables(tables) if tables else schema.empty_table()
