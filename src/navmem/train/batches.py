"""The order of global batches and the data position a checkpoint records.

Epoch ``e`` visits the samples in the permutation drawn from ``numpy.random.default_rng([seed, e])``,
cut into global batches of `batch_size` (the incomplete tail is dropped, so every optimiser step
sees the same number of samples). A position ``(epoch, offset)`` names the next global batch; it
depends on nothing but (seed, dataset size, batch size), so a resumed run reads exactly the batches
an uninterrupted one would, whatever the number of processes.

Each global batch is split across processes by accelerate (``split_batches=True``: process ``r`` of
``n`` loads items ``[r*b/n, (r+1)*b/n)`` of it), so the global batch, and with equal shares the mean
gradient, is the same for one process and for many.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from navmem.errors import NavmemError


@dataclass(frozen=True)
class Position:
    """The next global batch to read: `offset` batches into epoch `epoch`."""

    epoch: int = 0
    offset: int = 0


def epoch_batches(num_samples: int, batch_size: int, seed: int, epoch: int) -> list[list[int]]:
    """The global batches (sample indices) of one epoch, in order."""
    if num_samples < batch_size:
        raise NavmemError(f"the training data has {num_samples} samples, fewer than train.batch_size={batch_size}")
    order = np.random.default_rng([int(seed), int(epoch)]).permutation(num_samples)
    count = num_samples // batch_size
    return [order[i * batch_size:(i + 1) * batch_size].tolist() for i in range(count)]


class _BatchList:
    """A batch sampler over a fixed list of batches (accelerate shards it; it needs `batch_size`)."""

    def __init__(self, batches: Sequence[list[int]], batch_size: int) -> None:
        self.batches = list(batches)
        self.batch_size = batch_size
        self.drop_last = True

    def __iter__(self) -> Iterator[list[int]]:
        return iter(self.batches)

    def __len__(self) -> int:
        return len(self.batches)


def batch_stream(
    dataset: Dataset, collate: Callable[[list[Any]], Any], batch_size: int, seed: int, start: Position,
    prepare: Callable[[DataLoader], Any],
) -> Iterator[tuple[Any, Position]]:
    """Endless (local batch, position after it) from `start`; `prepare` is accelerate's loader preparation."""
    num = len(dataset)  # type: ignore[arg-type]
    epoch, offset = start.epoch, start.offset
    while True:
        batches = epoch_batches(num, batch_size, seed, epoch)
        if offset >= len(batches):
            raise NavmemError(f"data position (epoch {epoch}, batch {offset}) is past the {len(batches)} batches "
                              "of an epoch: the checkpoint was made on other data")
        if hasattr(dataset, "set_epoch"):
            dataset.set_epoch(epoch)  # per-item draws (memory lengths) follow the epoch
        # A generator of its own: a DataLoader draws its iterator's base seed from the global torch RNG
        # otherwise, so a resume mid-epoch would shift the dropout stream against an uninterrupted run.
        generator = torch.Generator().manual_seed(int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0]))
        loader = prepare(DataLoader(dataset, batch_sampler=_BatchList(batches[offset:], batch_size),
                                    collate_fn=collate, num_workers=0, generator=generator))
        for i, batch in enumerate(loader):
            done = offset + i + 1
            yield batch, (Position(epoch + 1, 0) if done == len(batches) else Position(epoch, done))
        epoch, offset = epoch + 1, 0


def fixed_batches(dataset: Dataset, collate: Callable[[list[Any]], Any], batch_size: int,
                  limit: int | None) -> Iterator[Any]:
    """The first `limit` batches of `dataset` in stored order (held-out losses), the tail included."""
    count = 0
    for start in range(0, len(dataset), batch_size):  # type: ignore[arg-type]
        if limit is not None and count >= limit:
            return
        items = [dataset[i] for i in range(start, min(start + batch_size, len(dataset)))]  # type: ignore[arg-type]
        count += 1
        yield collate(items)
