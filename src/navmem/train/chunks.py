"""Serving consecutive samples of one episode together, so a batch encodes each shared frame once.

Both CPU recipes batch *chunks*: up to `chunk` consecutive samples of one rollout, whose memories
overlap, so the policy's collator (which deduplicates frames) encodes each shared frame once per
batch; the vision tower dominates a CPU step, so this is where the time goes. `chunk_items` cuts
ordered groups into chunks, `SampleChunks` serves them as dataset items, and `FlattenChunks` turns
a list of chunks back into one batch through the policy's collator.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping, Sequence
from typing import Any

from torch.utils.data import Dataset

from navmem.errors import NavmemError


def chunk_items(groups: Mapping[Hashable, Sequence[tuple[Any, int]]], chunk: int) -> list[list[int]]:
    """Sample indices in chunks of up to `chunk`: each group (key -> (order key, index) pairs) sorted by
    its order key and cut in turn, groups in sorted key order (so the chunks do not depend on dict order)."""
    if chunk < 1:
        raise NavmemError(f"data.chunk must be >= 1, got {chunk}")
    items: list[list[int]] = []
    for key in sorted(groups):
        ordered = [i for _, i in sorted(groups[key])]
        items.extend(ordered[s:s + chunk] for s in range(0, len(ordered), chunk))
    return items


class SampleChunks(Dataset):
    """Items = the chunks of `items` (lists of indices into `samples`), each served as its samples."""

    def __init__(self, samples: Any, items: list[list[int]]) -> None:
        """`samples` any indexable dataset; `items` from `chunk_items`."""
        self.samples = samples
        self.items = items

    def set_epoch(self, epoch: int) -> None:
        """Passed on to the samples where they draw per epoch (the astra memory draws)."""
        if hasattr(self.samples, "set_epoch"):
            self.samples.set_epoch(epoch)

    def __len__(self) -> int:
        """Chunks served."""
        return len(self.items)

    def __getitem__(self, index: int) -> list[Any]:
        """The chunk's samples."""
        return [self.samples[i] for i in self.items[int(index)]]

    def num_samples(self) -> int:
        """Samples over every chunk."""
        return sum(len(c) for c in self.items)


class FlattenChunks:
    """Chunks -> one batch of all their samples, through `collate` (the policy's, which shares frames)."""

    def __init__(self, collate: Callable[[list[Any]], Any]) -> None:
        """`collate` maps a flat list of samples to a batch."""
        self.collate = collate

    def __call__(self, chunks: list[list[Any]]) -> Any:
        """The flattened samples, collated."""
        return self.collate([s for c in chunks for s in c])
