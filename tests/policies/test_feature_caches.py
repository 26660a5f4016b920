"""Several feature caches read as one: each key comes from the cache that holds it, in the keys' order, and a key
no cache holds (or two do) is refused by name."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from cache_builder import build

from navmem.errors import NavmemError
from navmem.policies.feature_caches import FeatureCaches


def test_each_key_is_read_from_the_cache_that_holds_it(tmp_path: Path) -> None:
    one = build(tmp_path / "data", episodes=[("ep00", [1, 2]), ("ep01", [0])])
    two = build(tmp_path / "dagger", episodes=[("ep05", [3, 4])])
    caches = FeatureCaches([one, two])
    keys = [("ep05", 4), ("ep00", 2), ("ep01", 0), ("ep05", 3), ("ep00", 1)]
    got = caches.lookup(keys)
    expected = torch.cat([(one if k[0] in ("ep00", "ep01") else two).lookup([k]) for k in keys])
    assert got.shape == (5, 16, 2, 2) and torch.equal(got, expected)
    assert len(caches) == 5 and ("ep05", 3) in caches and ("ep05", 1) not in caches
    assert caches.lookup([]).shape == (0, 16, 2, 2)
    with pytest.raises(NavmemError, match="no feature cache holds frame 5 of episode 'ep01'"):
        caches.lookup([("ep00", 1), ("ep01", 5)])
    with pytest.raises(NavmemError, match="2 feature caches hold frame 1 of episode 'ep00'"):
        FeatureCaches([one, one]).lookup([("ep00", 1), ("ep05", 3)])
    with pytest.raises(NavmemError, match="none given"):
        FeatureCaches([])
