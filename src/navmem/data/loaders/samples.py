"""Stored samples as the loaders read them: the reader protocol, the filtered sample table, memory slices.

The datasets (`navmem.data.loaders.coordinate.CoordinateDataset`, `navmem.data.loaders.action.ActionDataset`)
turn stored samples into model-agnostic ones; each policy's collator makes its tensors. What they share:

**Memory-length sampling** (`choose_memory_length`, `slice_memory`): with `memory_lengths=[8, 16, 32]`
each item draws one length uniformly from the list, caps it at the history it has, and keeps the most
recent frames (`memory_frames` are stored oldest first). Without a list the whole history is kept.

**Determinism**: item `i` of epoch `e` draws from `numpy.random.default_rng([seed, e, i])`, so a batch
depends only on (seed, epoch, indices), not on worker count or order; `make_dataloader` shuffles with a
`torch.Generator` seeded from (seed, epoch). Call `dataset.set_epoch(e)` between epochs.

**Reader**: anything with `samples`, `steps`, `episodes` (pyarrow tables or lists of row dicts, see
`navmem.data.store.shard`) and `frames(episode_id, indices) -> (N, H, W, 3) uint8`, such as
`navmem.data.store.dataset.open_dataset(root)`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor
from torch.utils.data import DataLoader, Dataset

from navmem.errors import NavmemError
from navmem.policies.backbone import frames_to_tensor

SAMPLE_FIELDS = ("sample_id", "episode_id", "pipeline", "instruction", "goal_kind", "answer", "answer_kind",
                 "answer_x", "answer_y", "memory_frames", "target_action", "goal_image_frame", "extra_json")


class SampleReader(Protocol):
    """What the loaders read: the store's tables and frame access (`navmem.data.store.dataset.Dataset`)."""

    samples: Any
    steps: Any
    episodes: Any

    def frames(self, episode_id: str, indices: Sequence[int]) -> np.ndarray:
        """Frames `indices` of one episode, (N, H, W, 3) uint8."""
        ...


# ----------------------------------------------------------------------------------- tables
def table_columns(table: Any, names: Sequence[str], what: str) -> dict[str, list]:
    """Columns of a pyarrow table or a list of row dicts, as Python lists; NavmemError on a missing one."""
    if callable(table) and not hasattr(table, "column_names"):
        table = table()
    if hasattr(table, "column_names"):  # pyarrow.Table (or anything shaped like it)
        missing = [n for n in names if n not in table.column_names]
        if missing:
            raise NavmemError(f"{what} table lacks columns {missing}; it has {list(table.column_names)}")
        return {n: table.column(n).to_pylist() for n in names}
    rows = list(table)
    for i, row in enumerate(rows):
        missing = [n for n in names if n not in row]
        if missing:
            raise NavmemError(f"{what} row {i} lacks columns {missing}")
    return {n: [row[n] for row in rows] for n in names}


class PoseIndex:
    """(episode_id, frame_index) → (position, heading) from the `steps` table."""

    def __init__(self, steps: Any) -> None:
        """Index every step that kept a frame."""
        cols = table_columns(steps, ("episode_id", "x", "y", "z", "heading", "frame_index"), "steps")
        self._poses: dict[tuple[str, int], tuple[tuple[float, float, float], float]] = {}
        for eid, x, y, z, h, fi in zip(*(cols[n] for n in ("episode_id", "x", "y", "z", "heading", "frame_index"))):
            if fi is not None and int(fi) >= 0:
                self._poses.setdefault((eid, int(fi)), ((float(x), float(y), float(z)), float(h)))

    def pose(self, episode_id: str, frame_index: int) -> tuple[tuple[float, float, float], float]:
        """The pose the frame was taken at."""
        try:
            return self._poses[(episode_id, int(frame_index))]
        except KeyError:
            raise NavmemError(f"steps table has no step with episode {episode_id!r} frame_index {frame_index}") from None


# ----------------------------------------------------------------------------------- memory length
def choose_memory_length(lengths: Sequence[int] | None, available: int, rng: np.random.Generator) -> int:
    """A memory length drawn uniformly from `lengths`, capped at `available`; all of it without a list."""
    if not lengths:
        return available
    return min(int(lengths[int(rng.integers(len(lengths)))]), available)


def slice_memory(frames: Sequence[int], length: int) -> list[int]:
    """The most recent `length` entries of an oldest-first history."""
    if length < 0:
        raise NavmemError(f"memory length must be >= 0, got {length}")
    return list(frames)[len(frames) - length :] if length else []


def check_lengths(lengths: Sequence[int] | None) -> list[int] | None:
    """`memory_lengths` as a list of ints (None stays None); NavmemError for an empty list or a length < 1."""
    if lengths is None:
        return None
    out = [int(x) for x in lengths]
    if not out or min(out) < 1:
        raise NavmemError(f"memory_lengths must be a non-empty list of lengths >= 1, got {list(lengths)}")
    return out


def resize_frames(frames: Tensor, size: tuple[int, int] | None) -> Tensor:
    """(N, 3, H, W) floats in [0, 1] → size (H', W') (bilinear, antialiased), still in [0, 1]."""
    if size is None or tuple(frames.shape[-2:]) == tuple(size) or frames.shape[0] == 0:
        return frames
    out = F.interpolate(frames, size=tuple(size), mode="bilinear", align_corners=False, antialias=True)
    return out.clamp_(0.0, 1.0)


def load_frames(reader: SampleReader, episode_id: str, indices: Sequence[int], size: tuple[int, int] | None) -> Tensor:
    """Frames `indices` of one episode as (N, 3, H, W) floats in [0, 1], resized to `size` (None: as stored)."""
    if not indices:
        h, w = size if size is not None else (0, 0)
        return torch.zeros((0, 3, h, w))
    rgb = reader.frames(episode_id, list(indices))
    return resize_frames(frames_to_tensor(rgb), size)


def is_eval_only(extra_json: str | None) -> bool:
    """True for samples the generator marked `"eval_only": true` in their extra_json."""
    if not extra_json:
        return False
    try:
        return bool(json.loads(extra_json).get("eval_only", False))
    except (ValueError, AttributeError):
        return False


class SampleTable:
    """The sample rows one dataset serves, filtered, as column lists."""

    def __init__(self, reader: SampleReader, keep: Any, splits: Sequence[str] | None,
                 pipelines: Sequence[str] | None, include_eval_only: bool = False) -> None:
        cols = table_columns(reader.samples, SAMPLE_FIELDS, "samples")
        split_of: dict[str, str] = {}
        if splits is not None:
            ep = table_columns(reader.episodes, ("episode_id", "split"), "episodes")
            split_of = dict(zip(ep["episode_id"], ep["split"]))
        rows = []
        for i in range(len(cols["sample_id"])):
            if pipelines is not None and cols["pipeline"][i] not in pipelines:
                continue
            if splits is not None and split_of.get(cols["episode_id"][i]) not in splits:
                continue
            # Composed multi-step episodes are evaluation-only (Move-to-Anything, Stage 3): never train on them.
            if not include_eval_only and is_eval_only(cols["extra_json"][i]):
                continue
            if keep(cols, i):
                rows.append(i)
        self.cols = cols
        self.rows = rows

    def row(self, index: int) -> dict[str, Any]:
        i = self.rows[index]
        return {n: self.cols[n][i] for n in SAMPLE_FIELDS}

    def row_and_memory(
        self, index: int, seed: int, epoch: int, lengths: Sequence[int] | None, cap: int | None = None,
        bank_every: int = 1,
    ) -> tuple[dict[str, Any], list[int]]:
        """Row `index` and its memory: the last L of its frames (every `bank_every`-th counting back from
        the current one), L drawn from `lengths` by (seed, epoch, index)."""
        if not 0 <= index < len(self.rows):
            raise IndexError(index)
        row = self.row(index)
        rng = np.random.default_rng([seed, epoch, index])
        history = list(row["memory_frames"] or [])
        if bank_every > 1:
            history = history[::-1][::bank_every][::-1]
        length = choose_memory_length(lengths, len(history), rng)
        return row, slice_memory(history, length if cap is None else min(length, cap))


def make_dataloader(
    dataset: Dataset, collate_fn: Any, batch_size: int, seed: int = 0, epoch: int = 0, shuffle: bool = True,
    num_workers: int = 0,
) -> DataLoader:
    """A DataLoader whose order depends only on (seed, epoch); also sets the dataset's epoch."""
    if batch_size < 1:
        raise NavmemError(f"batch_size must be >= 1, got {batch_size}")
    if hasattr(dataset, "set_epoch"):
        dataset.set_epoch(epoch)
    generator = torch.Generator()
    generator.manual_seed(int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0]))
    return DataLoader(dataset, batch_size=batch_size, shuffle=shuffle, collate_fn=collate_fn,
                      num_workers=num_workers, generator=generator)
