"""Fixtures for evaluation tests on the real simulator (see real_episodes.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from real_episodes import sample_real_episodes

from navmem.episode import save_episodes


@pytest.fixture(scope="session")
def real_episodes_file(tmp_path_factory) -> Path:
    """Ten single-step and two 3-segment episodes in one generated house."""
    path = tmp_path_factory.mktemp("real") / "episodes.json.gz"
    save_episodes(path, sample_real_episodes(10, 2))
    return path
