"""Torch datasets: stored samples → model-agnostic samples (each policy's collator makes its tensors).

Two kinds:

* coordinate-answer samples (`CoordinateDataset`): a sample's memory frames as float tensors in [0, 1]
  at the requested frame size, the pose each was taken at (from the `steps` table), the instruction
  and the answer text. Nothing here knows a tokenizer or a prompt layout: a policy's processing turns
  samples into its batches (`navmem.policies.astra.processing.AstraCollator` for the compressed-memory
  navigator).
* discrete-action policies (`ActionDataset` + `ActionCollator`): the history of frames up to a maximum
  length, the instruction and the action label. The collator left-pads histories, so `frames[:, -1]` is
  always the current frame, and returns a mask of real frames.

**Memory-length sampling** (`choose_memory_length`, `slice_memory`): with `memory_lengths=[8, 16, 32]`
each item draws one length uniformly from the list, caps it at the history it has, and keeps the most
recent frames (`memory_frames` are stored oldest first). Without a list the whole history is kept.

**Determinism**: item `i` of epoch `e` draws from `numpy.random.default_rng([seed, e, i])`, so a batch
depends only on (seed, epoch, indices), not on worker count or order; `make_dataloader` shuffles with a
`torch.Generator` seeded from (seed, epoch). Call `dataset.set_epoch(e)` between epochs.

**Reader**: anything with `samples`, `steps`, `episodes` (pyarrow tables or lists of row dicts, see
`navmem.data.shard`) and `frames(episode_id, indices) -> (N, H, W, 3) uint8`, such as
`navmem.data.store.open_dataset(root)`.

**Decision-sample settings** (the released code's layout; off by default): `bank_every=k` keeps every
k-th frame of the history counting back from the current one (memory banked every k steps while
walking; the current frame always stays); `max_frontiers=N` lists up to N of the decision's
candidate frontiers (map x, y), nearest to the agent first, always including a chosen frontier,
in the item's `frontiers` (a target decision lists the frontiers that were in view when it was made);
`current_views=True` appends the views all around the decision pose that the pipeline rendered
(`FrontierConfig.current_views`; view 0 is the current frame, already last in the memory, so the
others follow it, each with its own heading), as the released code's four views after turning in place.

**Image goals** (GOAT's third kind, `goal_kind == "image"`): with `include_goal_image` the goal frame is
put first among the frames, and the sample says so (`goal_image: True`); it has no pose.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from enum import Enum
from typing import Any, Protocol

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor
from torch.utils.data import DataLoader, Dataset

from navmem.errors import NavmemError
from navmem.policies.backbone import frames_to_tensor
from navmem.policies.coordinates import AnswerKind, format_answer

COORDINATE_KINDS = tuple(k.value for k in AnswerKind)
SAMPLE_FIELDS = ("sample_id", "episode_id", "pipeline", "instruction", "goal_kind", "answer", "answer_kind",
                 "answer_x", "answer_y", "memory_frames", "target_action", "goal_image_frame", "extra_json")


class SampleReader(Protocol):
    """What the loaders read: the store's tables and frame access (`navmem.data.store.Dataset`)."""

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


def _check_lengths(lengths: Sequence[int] | None) -> list[int] | None:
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


def _load_frames(reader: SampleReader, episode_id: str, indices: Sequence[int], size: tuple[int, int] | None) -> Tensor:
    if not indices:
        h, w = size if size is not None else (0, 0)
        return torch.zeros((0, 3, h, w))
    rgb = reader.frames(episode_id, list(indices))
    return resize_frames(frames_to_tensor(rgb), size)


def _is_eval_only(extra_json: str | None) -> bool:
    """True for samples the generator marked `"eval_only": true` in their extra_json."""
    if not extra_json:
        return False
    try:
        return bool(json.loads(extra_json).get("eval_only", False))
    except (ValueError, AttributeError):
        return False


class _SampleTable:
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
            # Composed multi-step episodes are evaluation-only (seed 001, Stage 3): never train on them.
            if not include_eval_only and _is_eval_only(cols["extra_json"][i]):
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


# ----------------------------------------------------------------------------------- coordinates
class AnswerStyle(str, Enum):
    """Which answer text a coordinate sample carries."""

    STORED = "stored"  # the stored answer text
    SENTENCE = "sentence"  # rebuilt with `format_answer` from answer_kind / answer_x / answer_y


class CoordinateDataset(Dataset):
    """Coordinate-answer samples (frontier / target): frames, their poses, instruction and answer text."""

    def __init__(
        self,
        reader: SampleReader,
        frame_size: tuple[int, int] | None,
        memory_lengths: Sequence[int] | None = None,
        seed: int = 0,
        answer_style: AnswerStyle | str = AnswerStyle.STORED,
        include_goal_image: bool = True,
        splits: Sequence[str] | None = None,
        pipelines: Sequence[str] | None = None,
        bank_every: int = 1,
        max_frontiers: int = 0,
        current_views: bool = False,
    ) -> None:
        """`frame_size` (H, W) resizes every frame (None keeps the stored size); see `AnswerStyle` and
        the module doc for `bank_every`, `max_frontiers` and `current_views`."""
        if isinstance(bank_every, bool) or not isinstance(bank_every, int) or bank_every < 1:
            raise NavmemError(f"bank_every must be an integer >= 1, got {bank_every!r}")
        if isinstance(max_frontiers, bool) or not isinstance(max_frontiers, int) or max_frontiers < 0:
            raise NavmemError(f"max_frontiers must be an integer >= 0, got {max_frontiers!r}")
        self.bank_every, self.max_frontiers, self.current_views = bank_every, max_frontiers, bool(current_views)
        try:
            self.answer_style = AnswerStyle(answer_style)
        except ValueError:
            valid = ", ".join(repr(s.value) for s in AnswerStyle)
            raise NavmemError(f"answer_style {answer_style!r} is not one of {valid}") from None
        self.reader = reader
        self.frame_size = None if frame_size is None else (int(frame_size[0]), int(frame_size[1]))
        self.memory_lengths = _check_lengths(memory_lengths)
        self.seed = int(seed)
        self.epoch = 0
        self.include_goal_image = bool(include_goal_image)
        self.table = _SampleTable(
            reader, lambda c, i: c["answer_kind"][i] in COORDINATE_KINDS and bool(c["answer"][i]), splits, pipelines
        )
        self.poses = PoseIndex(reader.steps)

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose memory lengths `__getitem__` draws."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        """Samples served."""
        return len(self.table.rows)

    def __getitem__(self, index: int) -> dict[str, Any]:
        """sample_id, instruction, answer, answer_kind, frames (N, 3, H, W) in [0, 1], poses, goal_image,
        memory_frames. `poses[i]` is (position, heading) of memory frame i; with `goal_image` the goal
        frame comes first in `frames`, so N = len(poses) + goal_image."""
        row, memory = self.table.row_and_memory(index, self.seed, self.epoch, self.memory_lengths,
                                                bank_every=self.bank_every)
        eid = row["episode_id"]
        poses = [self.poses.pose(eid, f) for f in memory]
        frame_ids = list(memory)
        if self.current_views:
            for frame, heading in current_views(row)[1:]:  # view 0 is the current frame, last in the memory
                poses.append((poses[-1][0], float(heading)))
                frame_ids.append(int(frame))
        goal = int(row["goal_image_frame"] if row["goal_image_frame"] is not None else -1)
        goal_image = self.include_goal_image and row["goal_kind"] == "image" and goal >= 0
        if goal_image:
            frame_ids.insert(0, goal)
        answer = str(row["answer"])
        if self.answer_style is AnswerStyle.SENTENCE:
            if row["answer_x"] is None or row["answer_y"] is None:
                raise NavmemError(f"sample {row['sample_id']!r} has no answer_x/answer_y to rebuild its answer")
            answer = format_answer(row["answer_kind"], float(row["answer_x"]), float(row["answer_y"]))
        return {
            "sample_id": row["sample_id"],
            "instruction": str(row["instruction"]),
            "answer": answer,
            "answer_kind": str(row["answer_kind"]),
            "frames": _load_frames(self.reader, eid, frame_ids, self.frame_size),
            "poses": poses,
            "goal_image": goal_image,
            "memory_frames": memory,
            "frontiers": listed_frontiers(row, self.max_frontiers),
            # which stored frame each of `frames` is, so a batch can encode a frame shared by samples once
            "frame_keys": [(str(eid), int(f)) for f in frame_ids],
        }


def current_views(row: dict[str, Any]) -> list[tuple[int, float]]:
    """The (frame index, heading) views all around a sample's decision pose; NavmemError when it has none."""
    views = json.loads(row["extra_json"]).get("current_views") if row.get("extra_json") else None
    if not views:
        raise NavmemError(f"sample {row['sample_id']!r} has no current views: generate the data with "
                          "current_views=4 (FrontierConfig / LifelongConfig) or load it with current_views=False")
    return [(int(f), float(h)) for f, h in views]


def listed_frontiers(row: dict[str, Any], limit: int) -> list[tuple[float, float]]:
    """Up to `limit` of a sample's candidate frontiers (map x, y), nearest first, a chosen frontier kept."""
    if limit <= 0 or not row.get("extra_json"):
        return []
    extra = json.loads(row["extra_json"])
    frontiers = extra.get("frontiers") or extra.get("fallback_frontiers") or []
    costs = extra.get("agent_costs") if extra.get("frontiers") else extra.get("fallback_agent_costs")
    if not frontiers:
        return []
    costs = list(costs) if costs and len(costs) == len(frontiers) else [0.0] * len(frontiers)
    order = sorted(range(len(frontiers)), key=lambda i: (costs[i], i))[:limit]
    chosen = int(extra.get("chosen", -1)) if row.get("answer_kind") == "frontier" and extra.get("frontiers") else -1
    if 0 <= chosen < len(frontiers) and chosen not in order:
        order[-1] = chosen
        order.sort(key=lambda i: (costs[i], i))
    return [(float(frontiers[i][0]), float(frontiers[i][1])) for i in order]


def stored_frame_size(reader: SampleReader) -> tuple[int, int]:
    """The one frame size a dataset holds (from its info, else its first memory frame); NavmemError if several."""
    sizes = (getattr(reader, "info", None) or {}).get("frames", {}).get("sizes_hw") or []
    if len(sizes) == 1:
        return int(sizes[0][0]), int(sizes[0][1])
    if sizes:
        raise NavmemError(f"the dataset holds frames of several sizes {sizes}; pass frame_size=(H, W)")
    cols = table_columns(reader.samples, ("episode_id", "memory_frames"), "samples")
    for eid, mem in zip(cols["episode_id"], cols["memory_frames"]):
        if mem:
            h, w = reader.frames(eid, [mem[0]]).shape[1:3]
            return int(h), int(w)
    raise NavmemError("cannot tell the frame size: no sample has a memory frame; pass frame_size=(H, W)")


# ----------------------------------------------------------------------------------- actions
class ActionDataset(Dataset):
    """Action samples (target_action >= 0): the last `max_history` frames, the instruction, the label."""

    def __init__(
        self,
        reader: SampleReader,
        max_history: int = 32,
        frame_size: tuple[int, int] | None = None,
        memory_lengths: Sequence[int] | None = None,
        seed: int = 0,
        splits: Sequence[str] | None = None,
        pipelines: Sequence[str] | None = None,
    ) -> None:
        """`memory_lengths` (optional) samples a shorter history per item; `max_history` caps it always."""
        if max_history < 1:
            raise NavmemError(f"max_history must be >= 1, got {max_history}")
        self.reader = reader
        self.max_history = int(max_history)
        self.frame_size = None if frame_size is None else (int(frame_size[0]), int(frame_size[1]))
        self.memory_lengths = _check_lengths(memory_lengths)
        self.seed = int(seed)
        self.epoch = 0
        self.table = _SampleTable(
            reader, lambda c, i: c["target_action"][i] is not None and int(c["target_action"][i]) >= 0, splits, pipelines
        )

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose memory lengths `__getitem__` draws."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        """Samples served."""
        return len(self.table.rows)

    def __getitem__(self, index: int) -> dict[str, Any]:
        """frames (T, 3, H, W) oldest first, action, instruction, goal_kind, sample_id, memory_frames."""
        row, memory = self.table.row_and_memory(index, self.seed, self.epoch, self.memory_lengths, self.max_history)
        return {
            "frames": _load_frames(self.reader, row["episode_id"], memory, self.frame_size),
            "action": int(row["target_action"]),
            "instruction": str(row["instruction"]),
            "goal_kind": str(row["goal_kind"]),
            "sample_id": row["sample_id"],
            "memory_frames": memory,
        }


class ActionCollator:
    """Left-pad frame histories (the current frame last), stack actions, optionally tokenise instructions."""

    def __init__(self, tokenizer: Any | None = None) -> None:
        """With a tokenizer the batch also carries `instruction_ids` / `instruction_mask` (right-padded)."""
        self.tokenizer = tokenizer

    def __call__(self, items: Sequence[dict[str, Any]]) -> dict[str, Any]:
        """frames (B, T, 3, H, W), frame_mask (B, T) bool, actions (B,), instructions, sample_ids."""
        if not items:
            raise NavmemError("cannot collate an empty batch")
        shapes = {tuple(it["frames"].shape[1:]) for it in items if it["frames"].shape[0]}
        if len(shapes) > 1:
            raise NavmemError(f"frames of one batch must share a size, got {sorted(shapes)}; set frame_size")
        c, h, w = shapes.pop() if shapes else (3, 0, 0)
        longest = max(int(it["frames"].shape[0]) for it in items)
        frames = torch.zeros((len(items), longest, c, h, w))
        frame_mask = torch.zeros((len(items), longest), dtype=torch.bool)
        for b, it in enumerate(items):
            n = int(it["frames"].shape[0])
            if n:
                frames[b, longest - n :] = it["frames"]
                frame_mask[b, longest - n :] = True
        batch = {
            "frames": frames,
            "frame_mask": frame_mask,
            "actions": torch.tensor([int(it["action"]) for it in items], dtype=torch.long),
            "instructions": [it["instruction"] for it in items],
            "sample_ids": [it["sample_id"] for it in items],
        }
        if self.tokenizer is not None:
            enc = self.tokenizer(batch["instructions"], padding=True, add_special_tokens=False, return_tensors="pt")
            batch["instruction_ids"] = enc["input_ids"]
            batch["instruction_mask"] = enc["attention_mask"]
        return batch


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
