"""`navmem house`: files written into a temporary directory."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from navmem.cli.main import main
from navmem.scene.generate import generate_house
from navmem.scene.house import House


def test_house_verb_without_views(tmp_path: Path) -> None:
    assert main(["house", "--seed", "0", "--rooms", "4", "--views", "0", "--out", str(tmp_path / "h")]) == 0
    assert House.load(tmp_path / "h" / "house.json") == generate_house(0, num_rooms=4)
    img = np.asarray(Image.open(tmp_path / "h" / "topdown.png"))
    assert img.ndim == 3 and img.shape[2] == 3
    assert not list((tmp_path / "h").glob("*.tmp"))


def test_house_verb_bad_rooms(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["house", "--seed", "0", "--rooms", "40", "--views", "0", "--out", str(tmp_path)]) == 2
    assert "--rooms must lie in 4..12, got 40" in capsys.readouterr().err


@pytest.mark.skipif(importlib.util.find_spec("navmem.sim.embedded") is None, reason="simulator not available")
def test_house_verb_with_views(tmp_path: Path) -> None:
    out = tmp_path / "v"
    rc = main(["house", "--seed", "0", "--rooms", "4", "--views", "2", "--size", "48", "--renderer", "numpy",
               "--out", str(out)])
    assert rc == 0
    for k in range(2):
        view = np.asarray(Image.open(out / f"view_{k}.png"))
        assert view.shape == (48, 48, 3)
        assert view.std() > 5  # a picture, not a blank


@pytest.mark.parametrize("flags, expected", [
    (["--seed", "-1"], "--seed: must be >= 0, got -1"),  # the CLI's own number check comes first
    (["--seed", "4294967296"], "--seed must lie in 0..2147483647, got 4294967296"),
    (["--seed", "0", "--views", "1000000"], "--views must be >= 0 and <= 64, got 1000000"),
    (["--seed", "0", "--views", "-2"], "--views must be >= 0 and <= 64, got -2"),
    (["--seed", "0", "--size", "100000"], "--size must lie in 8..2048, got 100000"),
    (["--seed", "0", "--size", "2"], "--size must lie in 8..2048, got 2"),
    (["--seed", "0", "--px-per-m", "1e9"], "--px-per-m must lie in (0, 400], got 1000000000.0"),
    (["--seed", "0", "--px-per-m", "-3"], "--px-per-m must lie in (0, 400], got -3.0"),
    (["--seed", "0", "--rooms", "0"], "--rooms must lie in 4..12, got 0"),
], ids=["negative-seed", "seed-past-31-bits", "huge-views", "negative-views", "huge-size", "tiny-size", "huge-scale",
        "negative-scale", "zero-rooms"])
def test_house_verb_bounds_every_number_before_writing(tmp_path: Path, capsys, flags: list[str], expected: str) -> None:
    """One line naming the flag, exit code 2, and not even the output directory made."""
    out = tmp_path / "h"
    assert main(["house", *flags, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [f"navmem house: error: {expected}"]
    assert not out.exists()
