"""Which houses: house-seed ranges as the command line writes them, and the train / val_unseen split.

A house range is "A:B" (seeds A..B-1, as Python slices) or a single seed "A", bounded before
anything is built from it. The split is a property of a scene id alone (`split_of`): every fifth
`scene_seed` is held out as "val_unseen", so any pipeline, task or evaluation agrees on it without
a split file.
"""

from __future__ import annotations

from collections.abc import Sequence

from navmem.errors import NavmemError
from navmem.scene.house import scene_id_for_seed, scene_seed

MAX_HOUSES = 100_000  # houses one command may sample: a longer range is a typo, refused before any work
MAX_SEED = 2**31 - 1
VAL_UNSEEN_MODULUS = 5  # scenes with scene_seed % 5 == 4 are held out: "val_unseen"
SPLITS = ("train", "val_unseen")


def parse_house_range(text: str) -> range:
    """'A:B' -> range(A, B) (B excluded, as Python slices); a single 'A' means just house A.

    Bounded before anything is built from it: 0 <= A < B <= 2**31 - 1 and at most MAX_HOUSES houses.
    """
    parts = text.split(":")
    try:
        if len(parts) == 1:
            a = int(parts[0])
            b = a + 1
        elif len(parts) == 2:
            a, b = int(parts[0]), int(parts[1])
        else:
            raise ValueError
    except ValueError:
        raise NavmemError(f"--houses {text!r}: expected A:B with 0 <= A < B (house seeds A..B-1), e.g. 0:10") from None
    if a < 0 or b < 0 or a > MAX_SEED or b > MAX_SEED + 1:
        raise NavmemError(f"--houses {text!r}: house seeds must lie in 0..{MAX_SEED}")
    if b <= a:
        raise NavmemError(f"--houses {text!r} selects no house (B must be greater than A; B is excluded)")
    if b - a > MAX_HOUSES:
        raise NavmemError(f"--houses {text!r}: {b - a} houses is more than the {MAX_HOUSES} one run may sample")
    return range(a, b)


def parse_houses(text: str) -> list[str]:
    """'A:B' -> the scene ids of house seeds A..B-1; NavmemError for a malformed, empty or huge range
    (bounded by `parse_house_range` before any list is built)."""
    return [scene_id_for_seed(seed) for seed in parse_house_range(text)]


def split_of(scene: str | int) -> str:
    """The split of a scene id (or a house seed): every fifth `scene_seed` (% 5 == 4) is val_unseen."""
    if isinstance(scene, str):
        key = scene_seed(scene)
    else:
        key = int(scene)
        if key < 0:
            raise NavmemError(f"house seed must be >= 0, got {scene}")
    return "val_unseen" if key % VAL_UNSEEN_MODULUS == VAL_UNSEEN_MODULUS - 1 else "train"


def houses_of_split(scenes: Sequence[str | int], split: str) -> list:
    """The scene ids (or seeds) of `split` ("train", "val_unseen" or "all") among `scenes`."""
    if split not in SPLITS + ("all",):
        raise NavmemError(f"unknown split {split!r}; choose one of: train, val_unseen, all")
    return [s for s in scenes if split == "all" or split_of(s) == split]


def as_scene_ids(scenes: Sequence[str | int]) -> list[str]:
    """Scene ids; an int stands for the navmem house of that seed (`scene_id_for_seed`)."""
    out = []
    for s in scenes:
        if isinstance(s, str):
            out.append(s)
        elif int(s) < 0:
            raise NavmemError(f"house seed must be >= 0, got {s}")
        else:
            out.append(scene_id_for_seed(int(s)))
    return out
