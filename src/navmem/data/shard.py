"""One house's worth of generated training data: the unit every pipeline produces and the store writes.

Generation is sharded by house. A pipeline's ``generate_shard(scene_id, config, sim) -> Shard``
returns one of these; :mod:`navmem.data.store` writes it atomically into a dataset directory.

Column values are plain Python scalars, lists and strings so that they map one-to-one onto
parquet columns; nested structures go into the ``info_json`` / ``extra_json`` strings.

Row shapes (the column names are part of the on-disk format; keep them exactly):

- ``episodes``: episode_id (str, unique in the dataset), scene_id (str),
  split (str), pipeline ("vlmb" | "frontier" | "lifelong"), instruction (str), num_steps (int),
  info_json (str).
- ``steps``: episode_id (str), step_index (int), x, y, z, heading (float), action (int, -1 if none),
  frame_index (int into that episode's frames, -1 if no frame kept).
- ``samples``: sample_id (str), episode_id (str), pipeline (str), instruction (str),
  goal_kind ("category" | "description" | "image" | "moveto"), goal_category (str),
  answer (str, e.g. "<coordinate>1.25, -3.50</coordinate>", "" for action-only samples),
  answer_kind ("frontier" | "target" | "action"), answer_x, answer_y (float or None),
  memory_frames (list[int]: frame indices of the episode, oldest first), target_action (int or -1),
  goal_image_frame (int or -1), extra_json (str).
- ``frames``: episode_id -> (N, H, W, 3) uint8 array in frame_index order.
- ``rejected``: rejected episodes/samples counted per named reason.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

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


@dataclass
class Shard:
    """Everything one pipeline generated for one house (see the module docstring for row shapes)."""

    scene_id: str
    episodes: list[dict] = field(default_factory=list)
    steps: list[dict] = field(default_factory=list)
    samples: list[dict] = field(default_factory=list)
    frames: dict[str, np.ndarray] = field(default_factory=dict)
    rejected: Counter[str] = field(default_factory=Counter)
