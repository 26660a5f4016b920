"""Batches of labelled frames from a ``vision`` dataset (`navmem.data.pipelines.vision`), at one size.

Two ways in, the same items:

- ``VisionFrames(root, size=(48, 48))`` is a map-style torch Dataset: item i is a dict of ``rgb``
  (H, W, 3) uint8 (or float32 in [0, 1] with ``rgb_float=True``), ``category`` (H, W) int64 (indices
  into `vision_frames.CATEGORY_NAMES`, 0 = nothing hit), ``depth`` (H, W) float32 metres, and
  ``index``; `collate_views` stacks them into (B, H, W, 3), (B, H, W), (B, H, W) and (B,). This is
  what the training loop's `navmem.train.batches.batch_stream` takes (it keeps the data position,
  epoch and batch offset, in the checkpoint's training_state manifest).
- ``VisionBatches(frames, batch_size, seed)`` iterates those batches itself, shuffled by
  ``default_rng([seed, epoch]).permutation`` exactly as `batch_stream` orders an epoch (the
  incomplete tail batch dropped), endlessly, epoch after epoch. Its `position` ``(epoch, offset)``
  is the next batch to read; ``state_dict()`` / ``load_state_dict()`` (or ``position=`` at
  construction) resume there, so a resumed run sees the batches an uninterrupted one would.

Items are in scene-id then frame order (the index a probe set keeps). ``size`` picks one of the
dataset's sizes (None: the only one; a dataset of several sizes needs it, and a size it lacks is
refused by name); ``splits`` keeps the houses of those splits. Reading a batch decodes its PNGs,
frames of one episode's row group read once.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from navmem.data.store.dataset import open_dataset
from navmem.errors import NavmemError


def dataset_sizes(episodes: Any) -> list[tuple[int, int]]:
    """The (H, W) frame sizes of a vision dataset's episodes table, sorted."""
    sizes = set()
    for info in episodes.column("info_json").to_pylist():
        meta = json.loads(info)
        sizes.add((int(meta["height"]), int(meta["width"])))
    return sorted(sizes)


class VisionFrames(Dataset):
    """The labelled frames of one size of a vision dataset (see the module doc)."""

    def __init__(self, root: str | Path, size: tuple[int, int] | int | None = None,
                 splits: Sequence[str] | None = None, rgb_float: bool = False) -> None:
        """Open `root` (a finished vision dataset) and index its frames of `size`."""
        self.dataset = open_dataset(root)
        if self.dataset.info.get("pipeline") != "vision":
            raise NavmemError(f"{root}: a {self.dataset.info.get('pipeline')!r} dataset, not a vision one "
                              "(make one with `navmem generate vision`)")
        episodes = self.dataset.episodes
        available = dataset_sizes(episodes)
        if isinstance(size, int) and not isinstance(size, bool):
            size = (size, size)
        if size is None:
            if len(available) != 1:
                raise NavmemError(f"{root}: size must be given, the dataset holds {_names(available)}")
            size = available[0]
        size = (int(size[0]), int(size[1]))
        if size not in available:
            raise NavmemError(f"size {size[0]}x{size[1]}: {root} holds frames of {_names(available) or 'no size'}")
        self.size = size
        self.rgb_float = bool(rgb_float)
        keep = None if splits is None else set(splits)
        rows = episodes.select(["episode_id", "split", "num_steps", "info_json"]).to_pylist()
        self.index: list[tuple[str, int]] = []
        for row in rows:
            meta = json.loads(row["info_json"])
            if (int(meta["height"]), int(meta["width"])) != size or (keep is not None and row["split"] not in keep):
                continue
            self.index.extend((row["episode_id"], i) for i in range(int(row["num_steps"])))
        if not self.index:
            raise NavmemError(f"{root}: no frames of size {size[0]}x{size[1]}"
                              + (f" in splits {sorted(keep)}" if keep is not None else ""))

    def __len__(self) -> int:
        """Frames served."""
        return len(self.index)

    def items(self, indices: Sequence[int]) -> list[dict[str, Any]]:
        """Items `indices`, in that order, each episode's frames read together."""
        by_episode: dict[str, list[int]] = {}
        for i in indices:
            if not 0 <= int(i) < len(self.index):
                raise NavmemError(f"frame index {i} is out of range (the set holds {len(self.index)})")
            by_episode.setdefault(self.index[int(i)][0], []).append(int(i))
        out: dict[int, dict[str, Any]] = {}
        for eid, members in by_episode.items():
            frames = [self.index[i][1] for i in members]
            rgb = self.dataset.frames(eid, frames)
            category, depth = self.dataset.labels(eid, frames)
            for k, i in enumerate(members):
                image = torch.from_numpy(np.ascontiguousarray(rgb[k]))
                out[i] = {"rgb": image.float() / 255.0 if self.rgb_float else image,
                          "category": torch.from_numpy(category[k].astype(np.int64)),
                          "depth": torch.from_numpy(np.ascontiguousarray(depth[k])), "index": i}
        return [out[int(i)] for i in indices]

    def __getitem__(self, index: int) -> dict[str, Any]:
        """rgb (H, W, 3), category (H, W) int64, depth (H, W) float32 metres, index."""
        return self.items([index])[0]


def collate_views(items: Sequence[dict[str, Any]]) -> dict[str, torch.Tensor]:
    """Stack items: rgb (B, H, W, 3), category (B, H, W) int64, depth (B, H, W) float32, index (B,)."""
    if not items:
        raise NavmemError("cannot collate an empty batch")
    return {"rgb": torch.stack([it["rgb"] for it in items]),
            "category": torch.stack([it["category"] for it in items]),
            "depth": torch.stack([it["depth"] for it in items]),
            "index": torch.tensor([int(it["index"]) for it in items], dtype=torch.long)}


class VisionBatches:
    """Endless seeded batches of a `VisionFrames`, resumable at `position` (see the module doc)."""

    def __init__(self, frames: VisionFrames, batch_size: int, seed: int = 0,
                 position: tuple[int, int] = (0, 0)) -> None:
        """`position` is (epoch, offset): the next batch to read."""
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise NavmemError(f"batch_size must be an int >= 1, got {batch_size!r}")
        if batch_size > len(frames):
            raise NavmemError(f"batch_size {batch_size} is more than the {len(frames)} frames of the set")
        self.frames = frames
        self.batch_size = batch_size
        self.seed = int(seed)
        self.batches_per_epoch = len(frames) // batch_size
        self.position = self._check((int(position[0]), int(position[1])))

    def _check(self, position: tuple[int, int]) -> tuple[int, int]:
        epoch, offset = position
        if epoch < 0 or not 0 <= offset < self.batches_per_epoch:
            raise NavmemError(f"data position (epoch {epoch}, batch {offset}) is outside the "
                              f"{self.batches_per_epoch} batches of an epoch: it was saved on other data")
        return position

    def epoch_order(self, epoch: int) -> np.ndarray:
        """The frame indices of one epoch, in reading order (as `batch_stream` shuffles)."""
        return np.random.default_rng([self.seed, int(epoch)]).permutation(len(self.frames))

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        """Batches from `position` on; `position` advances as each is yielded."""
        while True:
            epoch, offset = self.position
            order = self.epoch_order(epoch)
            for b in range(offset, self.batches_per_epoch):
                batch = collate_views(self.frames.items(order[b * self.batch_size:(b + 1) * self.batch_size].tolist()))
                done = b + 1
                self.position = (epoch + 1, 0) if done == self.batches_per_epoch else (epoch, done)
                yield batch

    def state_dict(self) -> dict[str, int]:
        """What a checkpoint's training_state keeps to resume the stream."""
        return {"epoch": self.position[0], "offset": self.position[1], "seed": self.seed,
                "batch_size": self.batch_size, "frames": len(self.frames)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume at a saved `state_dict()`; NavmemError when it was saved on other data or settings."""
        for key, have in (("seed", self.seed), ("batch_size", self.batch_size), ("frames", len(self.frames))):
            if key in state and int(state[key]) != have:
                raise NavmemError(f"data position was saved with {key}={state[key]}, this stream has {have}")
        self.position = self._check((int(state["epoch"]), int(state["offset"])))


def _names(sizes: Sequence[tuple[int, int]]) -> str:
    return ", ".join(f"{h}x{w}" for h, w in sizes)
