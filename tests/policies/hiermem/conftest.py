"""Shared tiny fixtures for the hierarchical-memory policy tests: cached policies and random frames."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from navmem.policies.hiermem.configuration import HierMemConfig
from navmem.policies.hiermem.modeling import HierMemPolicy
from navmem.policies.hiermem.tiny import tiny_policy


@functools.lru_cache(maxsize=16)
def _policy(config: HierMemConfig, seed: int, randomise: bool) -> HierMemPolicy:
    policy = tiny_policy(config, seed=seed).eval()
    if randomise:
        # the added modules start as identity / zero; give them values so the tests see them act
        gen = torch.Generator().manual_seed(seed + 7)
        with torch.no_grad():
            for module in (policy.time_embedding, policy.segment_embedding):
                if module is not None:
                    module.weight.copy_(torch.randn(module.weight.shape, generator=gen) * 0.2)
            if policy.slot_mlp is not None:
                w = policy.slot_mlp.fc2.weight
                w.copy_(torch.randn(w.shape, generator=gen) * 0.1)
    return policy


@pytest.fixture(scope="session")
def policy_of():
    """`policy_of(config, seed=0, randomise=True)` → a cached tiny policy in eval mode (do not mutate it)."""

    def get(config: HierMemConfig, seed: int = 0, randomise: bool = True) -> HierMemPolicy:
        return _policy(config, seed, randomise)

    return get


def make_frames(n: int, size: int = 40, seed: int = 0) -> list[np.ndarray]:
    """`n` random uint8 H×W×3 frames (not at the model's size, so resizing is exercised)."""
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, size=(size, size, 3), dtype=np.uint8) for _ in range(n)]


@pytest.fixture(scope="session")
def frames():
    """`frames(n, size=40, seed=0)` → random uint8 frames."""
    return make_frames
