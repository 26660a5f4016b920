"""Samples for discrete-action policies: a frame history, the instruction and the expert's action label.

`ActionDataset` serves the history of frames up to a maximum length, the instruction and the action
label. `ActionCollator` left-pads histories, so `frames[:, -1]` is always the current frame, and returns
a mask of real frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch.utils.data import Dataset

from navmem.data.loaders.samples import SampleReader, SampleTable, check_lengths, load_frames
from navmem.errors import NavmemError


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
        self.memory_lengths = check_lengths(memory_lengths)
        self.seed = int(seed)
        self.epoch = 0
        self.table = SampleTable(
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
            "frames": load_frames(self.reader, row["episode_id"], memory, self.frame_size),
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
