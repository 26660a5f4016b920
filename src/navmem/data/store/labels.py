"""Dense per-frame labels beside a shard's frames: a category map and depth, as PNGs in ``labels.parquet``.

Optional: only a shard whose pipeline gives labels (`Shard.labels`, the ``vision`` pipeline) has
the file, so every other dataset keeps exactly the files and bytes it always had. For an episode
with N frames the labels are a pair of (N, H, W) arrays of the frames' size:

- ``category``: uint8, an index into the generating pipeline's vocabulary (the manifest's
  ``labels.category_names``), stored as an 8-bit greyscale PNG;
- ``depth``: metres, stored as a 16-bit greyscale PNG of whole millimetres (0.5 mm rounding,
  0-65.535 m; the simulator's depth stops at its max_depth, 10 m by default). Millimetres in PNG
  are lossless at the precision the sensor is modelled to and about half the size of float16.

Rows are (episode_id, frame_index, category_png, depth_png), grouped into row groups exactly as
``frames.parquet`` is (one per chunk of FRAMES_PER_ROW_GROUP frames of an episode), so a frame and
its labels sit at the same (row group, row) of their two files.
"""

from __future__ import annotations

import io

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from navmem.errors import NavmemError

LABEL_SCHEMA = pa.schema([("episode_id", pa.string()), ("frame_index", pa.int64()),
                          ("category_png", pa.binary()), ("depth_png", pa.binary())])
DEPTH_SCALE = 1000.0  # stored units per metre (millimetres)
MAX_STORED_DEPTH = 65535  # the largest 16-bit value


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """Metres -> whole millimetres as uint16 (NaN and negatives as 0, beyond 65.535 m clipped)."""
    # float32 in place: this runs on every stored pixel, and nan_to_num on float64 cost a quarter of
    # the pipeline's time at 400x352.
    mm = np.multiply(np.asarray(depth, np.float32), np.float32(DEPTH_SCALE), dtype=np.float32)
    np.rint(mm, out=mm)
    mm[~(mm >= 0)] = 0  # NaN compares false: it goes with the negatives
    np.minimum(mm, MAX_STORED_DEPTH, out=mm)  # +inf included
    return mm.astype(np.uint16)


def mm_to_depth(mm: np.ndarray) -> np.ndarray:
    """Stored millimetres -> metres, float32."""
    return (np.asarray(mm, np.float32) / np.float32(DEPTH_SCALE)).astype(np.float32)


def _png(image: np.ndarray, compress_level: int) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    # uint8 (H, W) is Pillow's "L", uint16 (H, W) its "I;16": 8- and 16-bit greyscale PNGs.
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="PNG", compress_level=compress_level)
    return buf.getvalue()


def decode_label_png(data: bytes, dtype: type, where: str) -> np.ndarray:
    """An (H, W) array of `dtype` (uint8 or uint16) from a label PNG; NavmemError naming `where`."""
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as img:
            arr = np.asarray(img)
    except (OSError, ValueError) as exc:
        raise NavmemError(f"{where}: label does not decode as PNG ({exc})") from None
    if arr.ndim != 2 or arr.dtype != dtype:
        raise NavmemError(f"{where}: label PNG holds {arr.dtype} {arr.shape}, expected (H, W) {np.dtype(dtype)}")
    return arr


def check_labels(scene: str, labels: dict, n_frames: dict[str, int], frame_shapes: dict[str, tuple]) -> None:
    """Each episode's labels are (category uint8, depth float) of its frames' (N, H, W); NavmemError otherwise."""
    for eid, pair in labels.items():
        if eid not in n_frames or not n_frames[eid]:
            raise NavmemError(f"scene {scene}: labels for episode {eid!r}, which keeps no frames")
        if not isinstance(pair, tuple) or len(pair) != 2:
            raise NavmemError(f"scene {scene}: labels of episode {eid!r} must be a (category, depth) pair")
        category, depth = (np.asarray(a) for a in pair)
        want = (n_frames[eid], *frame_shapes[eid])
        if category.shape != want or category.dtype != np.uint8:
            raise NavmemError(f"scene {scene}: category labels of episode {eid!r} must be {want} uint8, "
                              f"got {category.shape} {category.dtype}")
        if depth.shape != want or not np.issubdtype(depth.dtype, np.floating):
            raise NavmemError(f"scene {scene}: depth labels of episode {eid!r} must be {want} float metres, "
                              f"got {depth.shape} {depth.dtype}")


def labels_bytes(episode_ids: list[str], labels: dict, rows_per_group: int, compress_level: int) -> tuple[bytes, int]:
    """The labels.parquet bytes (episodes in `episode_ids` order, grouped like frames.parquet) and its rows."""
    count = 0
    sink = pa.BufferOutputStream()
    with pq.ParquetWriter(sink, LABEL_SCHEMA, compression={"episode_id": "zstd", "frame_index": "zstd",
                                                           "category_png": "none", "depth_png": "none"},
                          write_statistics=["episode_id", "frame_index"]) as writer:
        for eid in episode_ids:
            if eid not in labels:
                continue
            category, depth = labels[eid]
            mm = depth_to_mm(depth)
            for start in range(0, len(category), rows_per_group):
                stop = min(start + rows_per_group, len(category))
                writer.write_table(pa.table({
                    "episode_id": [eid] * (stop - start),
                    "frame_index": list(range(start, stop)),
                    "category_png": [_png(category[i], compress_level) for i in range(start, stop)],
                    "depth_png": [_png(mm[i], compress_level) for i in range(start, stop)],
                }, schema=LABEL_SCHEMA))
                count += stop - start
    return sink.getvalue().to_pybytes(), count
