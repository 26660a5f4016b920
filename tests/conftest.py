"""Shared fixtures: generated houses reused across the whole test session (generation is ~0.1 s each)."""

from __future__ import annotations

import pytest

from navmem.scene.generate import generate_house
from navmem.scene.house import House


@pytest.fixture(scope="session")
def house() -> House:
    """A typical house: seed 3, its room count drawn from the seed."""
    return generate_house(3)


@pytest.fixture(scope="session")
def small_house() -> House:
    """A small four-room house for fast simulator and episode tests."""
    return generate_house(0, num_rooms=4)
