"""One scene's worth of generated training data: the unit every pipeline produces and the store writes.

Generation is sharded by scene. A pipeline's ``generate_shard(scene_id, config, sim) -> Shard``
returns one of these; :mod:`navmem.data.store` writes it atomically into a dataset directory.

Column values are plain Python scalars, lists and strings so that they map one-to-one onto
parquet columns; nested structures go into the ``info_json`` / ``extra_json`` strings.

Row shapes (the column names are part of the on-disk format; keep them exactly):

- ``episodes``: episode_id (str, unique in the dataset), scene_id (str, the shard's), split (str),
  pipeline ("vlmb" | "frontier" | "lifelong"), instruction (str), num_steps (int), info_json (str).
- ``steps``: episode_id (str), step_index (int), x, y, z, heading (float), action (int, -1 if none),
  frame_index (int into that episode's frames, -1 if no frame kept).
- ``samples``: sample_id (str), episode_id (str), pipeline (str), instruction (str),
  goal_kind ("category" | "description" | "image" | "moveto"), goal_category (str),
  answer (str, e.g. "<coordinate>1.25, -3.50</coordinate>", "" for action-only samples),
  answer_kind ("frontier" | "target" | "action"), answer_x, answer_y (float or None),
  memory_frames (list[int]: frame indices of the episode, oldest first), target_action (int or -1),
  goal_image_frame (int or -1), extra_json (str).
- ``frames``: episode_id -> (N, H, W, 3) uint8 array in frame_index order.
- ``labels`` (optional, `navmem.data.store.labels`): episode_id -> (category (N, H, W) uint8, depth
  (N, H, W) float metres) of that episode's frames; written as ``labels.parquet`` only when present.
- ``rejected``: rejected episodes/samples counted per named reason.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa

from navmem.errors import NavmemError

EPISODE_COLUMNS: tuple[str, ...] = (
    "episode_id",
    "scene_id",
    "split",
    "pipeline",
    "instruction",
    "num_steps",
    "info_json",
)
STEP_COLUMNS: tuple[str, ...] = (
    "episode_id",
    "step_index",
    "x",
    "y",
    "z",
    "heading",
    "action",
    "frame_index",
)
SAMPLE_COLUMNS: tuple[str, ...] = (
    "sample_id",
    "episode_id",
    "pipeline",
    "instruction",
    "goal_kind",
    "goal_category",
    "answer",
    "answer_kind",
    "answer_x",
    "answer_y",
    "memory_frames",
    "target_action",
    "goal_image_frame",
    "extra_json",
)

# The parquet types of the columns above (navmem.data.store writes them).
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

_SCENE_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,199}")  # safe as one directory name


@dataclass
class Shard:
    """Everything one pipeline generated for one scene (see the module docstring for row shapes)."""

    scene_id: str
    episodes: list[dict] = field(default_factory=list)
    steps: list[dict] = field(default_factory=list)
    samples: list[dict] = field(default_factory=list)
    frames: dict[str, np.ndarray] = field(default_factory=dict)
    labels: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    rejected: Counter[str] = field(default_factory=Counter)


def check_scene_id(scene_id: object) -> str:
    """`scene_id` when it can name a shard directory; NavmemError naming it otherwise."""
    if not isinstance(scene_id, str) or not _SCENE_ID.fullmatch(scene_id):
        raise NavmemError(f"scene id {scene_id!r} cannot name a shard: use letters, digits, '_', '.' "
                          "and '-' (at most 200, not starting with '.' or '-')")
    return scene_id


def shard_table(rows: list[dict], schema: pa.Schema, what: str, scene_id: str) -> pa.Table:
    """Rows -> a typed table, rejecting rows whose keys differ from the contract's columns."""
    names = set(schema.names)
    for i, row in enumerate(rows):
        keys = set(row)
        if keys != names:
            missing, extra = sorted(names - keys), sorted(keys - names)
            raise NavmemError(f"scene {scene_id}: {what} row {i} does not match the shard contract "
                              f"(missing {missing}, unexpected {extra}; extra fields go in *_json)")
    try:
        return pa.Table.from_pylist(rows, schema=schema)
    except (pa.ArrowException, TypeError, ValueError) as exc:
        raise NavmemError(f"scene {scene_id}: {what} rows have a wrongly typed value ({exc})") from None


def check_shard(shard: Shard) -> dict[str, int]:
    """Cross-table consistency of a shard (every reference points at a real episode and frame); frames per episode."""
    scene = check_scene_id(shard.scene_id)
    ids = [str(e["episode_id"]) for e in shard.episodes]
    if len(set(ids)) != len(ids):
        dup = sorted(k for k, v in Counter(ids).items() if v > 1)
        raise NavmemError(f"scene {scene}: duplicate episode ids {dup[:5]}")
    for e in shard.episodes:
        if e.get("scene_id") != scene:
            raise NavmemError(f"scene {scene}: episode {e.get('episode_id')!r} names scene {e.get('scene_id')!r}")
    n_frames = {eid: 0 for eid in ids}
    for eid, frames in shard.frames.items():
        if eid not in n_frames:
            raise NavmemError(f"scene {scene}: frames for unknown episode {eid!r}")
        arr = np.asarray(frames)
        if arr.ndim != 4 or arr.shape[-1] != 3 or arr.dtype != np.uint8:
            raise NavmemError(f"scene {scene}: frames of episode {eid!r} must be (N, H, W, 3) uint8, "
                              f"got {arr.shape} {arr.dtype}")
        n_frames[eid] = int(arr.shape[0])

    def check_frame(eid: str, index: int, what: str) -> None:
        if eid not in n_frames:
            raise NavmemError(f"scene {scene}: {what} refers to unknown episode {eid!r}")
        if index != -1 and not 0 <= index < n_frames[eid]:
            raise NavmemError(f"scene {scene}: {what} of episode {eid!r} refers to frame {index}, "
                              f"but the episode keeps {n_frames[eid]} frames")

    for s in shard.steps:
        check_frame(str(s["episode_id"]), int(s["frame_index"]), f"step {s['step_index']}")
    sample_ids = [str(s["sample_id"]) for s in shard.samples]
    if len(set(sample_ids)) != len(sample_ids):
        raise NavmemError(f"scene {scene}: duplicate sample ids")
    for s in shard.samples:
        eid = str(s["episode_id"])
        for idx in s["memory_frames"]:
            check_frame(eid, int(idx), f"sample {s['sample_id']} memory frame")
        check_frame(eid, int(s["goal_image_frame"]), f"sample {s['sample_id']} goal image")
    return n_frames
