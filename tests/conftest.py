"""Shared fixtures: generated houses reused across the whole test session (generation is ~0.1 s each)."""

from __future__ import annotations

import re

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


# pytest-xdist refuses to run when its workers collect different test ids, so every id must be
# the same in every process and every second. pytest spells bytes, floats and strings into ids
# verbatim (gzip output carries a timestamp, a repr may carry an address); objects it names by
# position, which is stable. Anything else that could vary must come with explicit ids.
_ADDRESS = re.compile(r"0x[0-9a-fA-F]{6,}")


def pytest_make_parametrize_id(config: pytest.Config, val: object, argname: str) -> str | None:
    """Refuse parametrize values whose automatic id could differ between two collections."""
    if isinstance(val, (bytes, bytearray, memoryview)):
        raise pytest.UsageError(
            f"parametrize value for {argname!r} is bytes ({bytes(val)[:16]!r}...): its id may differ "
            "between collections; pass ids=[...]"
        )
    if isinstance(val, str) and _ADDRESS.search(val):
        raise pytest.UsageError(f"parametrize value for {argname!r} looks like a memory address: {val!r}; pass ids=[...]")
    return None  # pytest's own id: scalars verbatim, other objects argname + index (both stable)
