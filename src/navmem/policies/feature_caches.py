"""Several feature caches read as one: a run whose frames come from several data directories keeps each
directory's frozen-tower features beside it (`navmem.policies.feature_cache`), and its collator looks every
(episode_id, frame) key up in the one cache that holds it: hiermem's dataset and its DAgger rounds, astra's
frontier and lifelong datasets.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from navmem.errors import NavmemError


class FeatureCaches:
    """Several feature caches as one ``lookup``: each (episode_id, frame) key read from the one cache holding it."""

    def __init__(self, caches: Sequence[Any]) -> None:
        """`caches`: `FeatureCache`s (or anything with ``lookup(keys)``, ``key in cache`` and ``len``), at least one."""
        if not caches:
            raise NavmemError("feature caches: none given")
        self.caches = list(caches)

    def __len__(self) -> int:
        """The frames the caches hold, summed (the caches of one run hold disjoint frames)."""
        return sum(len(c) for c in self.caches)

    def __contains__(self, key: object) -> bool:
        """Whether some cache holds (episode_id, frame)."""
        return any(key in c for c in self.caches)

    def lookup(self, keys: Sequence[tuple[str, int]]) -> torch.Tensor:
        """(n, *shape) features of `keys` in their order; NavmemError naming a key no cache holds, or two do (two
        directories with one episode id: which features are meant cannot be told)."""
        if len(self.caches) == 1 or not keys:
            return self.caches[0].lookup(keys)
        owner = []
        for episode_id, frame in keys:
            key = (episode_id, int(frame))
            holders = [i for i, cache in enumerate(self.caches) if key in cache]
            if len(holders) != 1:
                where = "no feature cache holds" if not holders else f"{len(holders)} feature caches hold"
                raise NavmemError(f"{where} frame {frame} of episode {episode_id!r}")
            owner.append(holders[0])
        out: torch.Tensor | None = None
        for i, cache in enumerate(self.caches):
            rows = [r for r, o in enumerate(owner) if o == i]
            if rows:
                part = cache.lookup([keys[r] for r in rows])
                if out is None:
                    out = part.new_empty((len(keys), *part.shape[1:]))
                out[rows] = part
        assert out is not None  # keys were given, each held by one cache
        return out
