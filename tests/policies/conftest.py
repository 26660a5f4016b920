"""Shared tiny fixtures for the model tests: offline tokenizer and random-weight navigators."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from navmem.policies.astra.modeling import QwenNavigator
from navmem.policies.astra.tiny import tiny_navigator, tiny_tokenizer


@functools.lru_cache(maxsize=8)
def _navigator(rate: int) -> QwenNavigator:
    return tiny_navigator(rate=rate, seed=0).eval()


@pytest.fixture(scope="session")
def tok():
    """The offline tokenizer with Qwen's special tokens."""
    return tiny_tokenizer()


@pytest.fixture(scope="session")
def navigator():
    """`navigator(rate)` → a cached tiny navigator in eval mode (do not mutate it)."""
    return _navigator


def random_frames(n: int, height: int, width: int, seed: int = 0) -> torch.Tensor:
    """Float frames in [0, 1] built from uint8 images (what the simulator gives)."""
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, size=(n, height, width, 3), dtype=np.uint8)
    return torch.from_numpy(img).permute(0, 3, 1, 2).float() / 255.0


@pytest.fixture(scope="session")
def frames_of():
    """`frames_of(n, h, w, seed=0)` → random float frames in [0, 1]."""
    return random_frames
