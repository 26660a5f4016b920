"""Coordinate-answer samples (frontier / target) for a policy that answers with map coordinates.

`CoordinateDataset` serves a sample's memory frames as float tensors in [0, 1] at the requested frame
size, the pose each was taken at (from the `steps` table), the instruction and the answer text. Nothing
here knows a tokenizer or a prompt layout: a policy's processing turns samples into its batches
(`navmem.policies.astra.processing.AstraCollator` for the compressed-memory navigator). `MixedSamples`
serves several such datasets (a run's frontier and lifelong data) as one.

**Decision-sample settings** (the released code's layout; off by default): `bank_every=k` keeps every
k-th frame of the history counting back from the current one (memory banked every k steps while
walking; the current frame always stays); `max_frontiers=N` lists up to N of the decision's
candidate frontiers (map x, y), nearest to the agent first, always including a chosen frontier,
in the item's `frontiers` (a target decision lists the frontiers that were in view when it was made);
`current_views=True` appends the views all around the decision pose that the pipeline rendered
(`FrontierConfig.current_views`; view 0 is the current frame, already last in the memory, so the
others follow it, each with its own heading), as the released code's four views after turning in place.

**Without pixels** (``pixels=False``): when a policy reads its frozen tower's features of the frames
from a cache (`navmem.policies.feature_cache`), decoding the frames would be wasted: ``frames`` is
None and the sample's ``frame_keys`` say which stored frames it shows. `frame_keys(index)` gives
those keys alone, so a cache can be built over exactly the frames the samples use.

**Image goals** (GOAT's third kind, `goal_kind == "image"`): with `include_goal_image` the goal frame is
put first among the frames, and the sample says so (`goal_image: True`); it has no pose.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from enum import Enum
from typing import Any

from torch.utils.data import Dataset

from navmem.data.loaders.samples import PoseIndex, SampleReader, SampleTable, check_lengths, load_frames, table_columns
from navmem.errors import NavmemError
from navmem.policies.coordinates import AnswerKind, format_answer

COORDINATE_KINDS = tuple(k.value for k in AnswerKind)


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
        pixels: bool = True,
    ) -> None:
        """`frame_size` (H, W) resizes every frame (None keeps the stored size); see `AnswerStyle` and
        the module doc for `bank_every`, `max_frontiers`, `current_views` and `pixels`."""
        if isinstance(bank_every, bool) or not isinstance(bank_every, int) or bank_every < 1:
            raise NavmemError(f"bank_every must be an integer >= 1, got {bank_every!r}")
        if isinstance(max_frontiers, bool) or not isinstance(max_frontiers, int) or max_frontiers < 0:
            raise NavmemError(f"max_frontiers must be an integer >= 0, got {max_frontiers!r}")
        self.bank_every, self.max_frontiers, self.current_views = bank_every, max_frontiers, bool(current_views)
        self.pixels = bool(pixels)
        try:
            self.answer_style = AnswerStyle(answer_style)
        except ValueError:
            valid = ", ".join(repr(s.value) for s in AnswerStyle)
            raise NavmemError(f"answer_style {answer_style!r} is not one of {valid}") from None
        self.reader = reader
        self.frame_size = None if frame_size is None else (int(frame_size[0]), int(frame_size[1]))
        self.memory_lengths = check_lengths(memory_lengths)
        self.seed = int(seed)
        self.epoch = 0
        self.include_goal_image = bool(include_goal_image)
        self.table = SampleTable(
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
        """sample_id, instruction, answer, answer_kind, frames (N, 3, H, W) in [0, 1] (None without pixels),
        poses, goal_image, memory_frames, frame_keys. `poses[i]` is (position, heading) of memory frame i;
        with `goal_image` the goal frame comes first in `frames`, so N = len(poses) + goal_image."""
        row, memory, frame_ids, goal_image = self._frames(index)
        eid = row["episode_id"]
        poses = [self.poses.pose(eid, f) for f in memory]
        if self.current_views:
            for _, heading in current_views(row)[1:]:  # view 0 is the current frame, last in the memory
                poses.append((poses[-1][0], float(heading)))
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
            "frames": load_frames(self.reader, eid, frame_ids, self.frame_size) if self.pixels else None,
            "poses": poses,
            "goal_image": goal_image,
            "memory_frames": memory,
            "frontiers": listed_frontiers(row, self.max_frontiers),
            # which stored frame each of `frames` is, so a batch can encode a frame shared by samples once
            "frame_keys": [(str(eid), int(f)) for f in frame_ids],
        }

    def frame_keys(self, index: int) -> list[tuple[str, int]]:
        """The (episode_id, frame) keys of sample `index`'s frames, in order, read without its pixels."""
        row, _, frame_ids, _ = self._frames(index)
        return [(str(row["episode_id"]), int(f)) for f in frame_ids]

    def _frames(self, index: int) -> tuple[dict[str, Any], list[int], list[int], bool]:
        """Row `index`, its memory, every frame it shows (goal image, memory, current views) and whether the
        first is its goal image."""
        row, memory = self.table.row_and_memory(index, self.seed, self.epoch, self.memory_lengths,
                                                bank_every=self.bank_every)
        frame_ids = list(memory)
        if self.current_views:
            frame_ids += [int(frame) for frame, _ in current_views(row)[1:]]
        goal = int(row["goal_image_frame"] if row["goal_image_frame"] is not None else -1)
        goal_image = self.include_goal_image and row["goal_kind"] == "image" and goal >= 0
        if goal_image:
            frame_ids.insert(0, goal)
        return row, list(memory), frame_ids, goal_image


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


def navigator_frame_size(navigator: Any, reader: Any, frame_size: tuple[int, int] | None = None) -> tuple[int, int]:
    """The frame size to load samples at: the navigator's fixed one, else `frame_size`, else the stored one."""
    size = navigator.config.frame_size or frame_size or stored_frame_size(reader)
    return int(size[0]), int(size[1])


class MixedSamples(Dataset):
    """Several coordinate datasets served as one (the frontier and lifelong data of one run), epochs passed on to each."""

    def __init__(self, parts: list[Any]) -> None:
        """`parts`: `CoordinateDataset`s (empty ones allowed)."""
        self.parts = [p for p in parts if len(p)]
        self.offsets = [0]
        for p in self.parts:
            self.offsets.append(self.offsets[-1] + len(p))

    def set_epoch(self, epoch: int) -> None:
        """Every part draws its memory lengths for `epoch`."""
        for p in self.parts:
            p.set_epoch(epoch)

    def __len__(self) -> int:
        """Samples over every part."""
        return self.offsets[-1]

    def _locate(self, index: int) -> tuple[Any, int]:
        if not 0 <= index < len(self):
            raise IndexError(index)
        k = max(i for i, o in enumerate(self.offsets[:-1]) if o <= index)
        return self.parts[k], index - self.offsets[k]

    def __getitem__(self, index: int) -> dict[str, Any]:
        """Sample `index` of the concatenation."""
        part, i = self._locate(index)
        return part[i]

    def key_of(self, index: int) -> tuple[str, str]:
        """(episode id, sample id) of sample `index`, without loading its frames."""
        part, i = self._locate(index)
        row = part.table.row(i)
        return str(row["episode_id"]), str(row["sample_id"])
