"""Repeated and interleaved timing: the figures every benchmark prints.

A figure timed once on a shared machine measures the neighbours as much as the code. So every timed
figure here is the median of at least `MIN_REPEATS` runs, printed with the minimum and maximum beside
it, and a ratio between two measurements is taken over rounds in which the two sides alternate in
one process (A B A B ...): each round's ratio sees one state of the machine, and the median over
rounds discards the rounds a burst of load hit on one side only.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

MIN_REPEATS = 5


@dataclass(frozen=True)
class Timing:
    """Seconds of repeated runs of one piece of work."""

    median: float
    min: float
    max: float
    n: int

    @classmethod
    def of(cls, seconds: list[float]) -> Timing:
        """The summary of a list of run times (at least one)."""
        if not seconds:
            raise ValueError("Timing.of needs at least one run")
        return cls(statistics.median(seconds), min(seconds), max(seconds), len(seconds))

    def fields(self, name: str, digits: int = 4) -> dict[str, float | int]:
        """`{name}_s` (the median), `{name}_min_s`, `{name}_max_s`, for a JSON line."""
        return {
            f"{name}_s": round(self.median, digits),
            f"{name}_min_s": round(self.min, digits),
            f"{name}_max_s": round(self.max, digits),
        }


def synchronizer(device: Any) -> Callable[[], None]:
    """A function that waits for queued work on `device` (a torch.device; a no-op on CPU)."""
    if getattr(device, "type", "cpu") != "cuda":
        return lambda: None
    import torch

    return lambda: torch.cuda.synchronize(device)


def time_once(fn: Callable[[], object], sync: Callable[[], None] = lambda: None) -> float:
    """Seconds one call of `fn` takes, `sync` called before and after (device queues drained)."""
    sync()
    t0 = time.perf_counter()
    fn()
    sync()
    return time.perf_counter() - t0


def repeat(fn: Callable[[], object], repeats: int = MIN_REPEATS, sync: Callable[[], None] = lambda: None) -> Timing:
    """`fn` timed `max(repeats, MIN_REPEATS)` times."""
    return Timing.of([time_once(fn, sync) for _ in range(max(repeats, MIN_REPEATS))])


def interleaved(
    work: Mapping[str, Callable[[], object]], rounds: int = MIN_REPEATS, sync: Callable[[], None] = lambda: None
) -> dict[str, list[float]]:
    """Each piece of `work` timed once per round, in order, for `max(rounds, MIN_REPEATS)` rounds."""
    times: dict[str, list[float]] = {name: [] for name in work}
    for _ in range(max(rounds, MIN_REPEATS)):
        for name, fn in work.items():
            times[name].append(time_once(fn, sync))
    return times


def paired_ratio(numerator: list[float], denominator: list[float]) -> Timing:
    """Per-round ratios of two interleaved series, summarised (the median is the figure to quote)."""
    if len(numerator) != len(denominator) or not numerator:
        raise ValueError("paired_ratio needs two series of the same non-zero length")
    return Timing.of([a / b for a, b in zip(numerator, denominator, strict=True)])
