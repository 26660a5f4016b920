"""Training-only labels read off the simulator's instance masks: where the goal is, and what each cell shows.

A bc rollout records, per frame, two things the policy never sees as input but may learn to predict
(the hierarchical-memory policy's auxiliary heads, `navmem.policies.hiermem.configuration`):

* `target_view` — the fraction of the frame the goal object covers and its pixels' mean column;
* `category_grid` — a GRID x GRID grid of semantic classes (`SEMANTIC_CLASSES`: nothing, the house
  generator's furniture categories, then the structure), each cell the class that dominates it;
  `pool_category_grid` pools such a grid to a policy's coarser token grid by the same vote.

The vote (`dominant_classes`) lets furniture win a cell from the wall behind it once it covers
enough of the cell, so small objects are not erased; it is shared by the cell and the token level.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from navmem.errors import NavmemError
from navmem.scene.categories import CATEGORIES

STRUCTURE_CLASSES = ("wall", "door", "floor", "ceiling")
SEMANTIC_CLASSES = ("nothing", *CATEGORIES, *STRUCTURE_CLASSES)
FIRST_STRUCTURE = len(SEMANTIC_CLASSES) - len(STRUCTURE_CLASSES)  # classes 1..FIRST_STRUCTURE-1 are furniture
GRID = 12  # cells a side of `category_grid` (pools evenly to token grids of 1, 2, 3, 4, 6 and 12)
FURNITURE_MIN_FRACTION = 1 / 32  # of a cell: fewer furniture pixels let the structure's class win


def semantic_classes() -> tuple[str, ...]:
    """Class names of `category_grid`, index 0 = nothing hit."""
    return SEMANTIC_CLASSES


def target_view(semantic: Any, object_id: int | None) -> tuple[float, float | None]:
    """The fraction of `semantic` that shows `object_id`, and its mean column in [-1, 1] (None if unseen)."""
    if object_id is None or semantic is None:
        return 0.0, None
    mask = np.asarray(semantic) == int(object_id)
    pixels = int(mask.sum())
    if pixels == 0:
        return 0.0, None
    columns = np.nonzero(mask)[1]
    return pixels / mask.size, float((columns.mean() + 0.5) / mask.shape[1] * 2.0 - 1.0)


class ClassLookup:
    """Instance id -> semantic class of one scene, as sorted arrays (built once, looked up every frame)."""

    def __init__(self, classes: Mapping[int, int]) -> None:
        """`classes` maps instance ids to indices of SEMANTIC_CLASSES; ids not in it read as 0."""
        self.ids = np.array(sorted(classes), dtype=np.int64)
        self.classes = np.array([classes[i] for i in self.ids.tolist()], dtype=np.int64)

    def __bool__(self) -> bool:
        return bool(len(self.ids))

    def __call__(self, semantic: np.ndarray) -> np.ndarray:
        """The class of every pixel of an instance-id image."""
        pos = np.clip(np.searchsorted(self.ids, semantic), 0, len(self.ids) - 1)
        return np.where(self.ids[pos] == semantic, self.classes[pos], 0)


def instance_classes(sim: Any) -> ClassLookup:
    """The loaded scene's `ClassLookup` (categories outside SEMANTIC_CLASSES -> 0; empty without a scene graph)."""
    index = {name: i for i, name in enumerate(SEMANTIC_CLASSES)}
    try:
        objects = sim.scene_graph().objects
    except (AttributeError, NotImplementedError):
        return ClassLookup({})
    return ClassLookup({int(o.instance_id): index.get(str(o.category), 0) for o in objects})


def dominant_classes(counts: np.ndarray, furniture_min: np.ndarray | int) -> np.ndarray:
    """(cells, classes) pixel or sub-cell counts -> each cell's class.

    The most frequent furniture class when it has at least `furniture_min` counts (per cell or one
    number), else the most frequent structure class, else 0.
    """
    furniture, structure = counts[:, 1:FIRST_STRUCTURE], counts[:, FIRST_STRUCTURE:]
    return np.where(furniture.max(1) >= np.maximum(1, furniture_min), 1 + furniture.argmax(1),
                    np.where(structure.max(1) > 0, FIRST_STRUCTURE + structure.argmax(1), 0))


def _counts(cell: np.ndarray, cls: np.ndarray, cells: int) -> np.ndarray:
    """(cells, classes) histogram of class `cls` per cell index `cell` (flat arrays)."""
    n = len(SEMANTIC_CLASSES)
    return np.bincount(cell * n + cls, minlength=cells * n).reshape(cells, n)


def category_grid(semantic: Any, classes: ClassLookup | Mapping[int, int], cells: int = GRID) -> np.ndarray:
    """(cells, cells) uint8: each cell's dominant class (module doc), furniture from FURNITURE_MIN_FRACTION of it."""
    lookup = classes if isinstance(classes, ClassLookup) else ClassLookup(classes)
    sem = np.asarray(semantic)
    if sem.ndim != 2 or not lookup:
        return np.zeros((cells, cells), np.uint8)
    h, w = sem.shape
    cell = (np.arange(h)[:, None] * cells // h) * cells + (np.arange(w)[None, :] * cells // w)
    counts = _counts(cell.ravel(), lookup(sem).ravel(), cells * cells)
    best = dominant_classes(counts, counts.sum(1) * FURNITURE_MIN_FRACTION)
    return best.reshape(cells, cells).astype(np.uint8)


def pool_category_grid(grid_hex: str | None, side: int) -> np.ndarray:
    """A sample's `category_grid` (hex of GRID² classes) pooled to a (side, side) token grid, int64.

    Each token takes the dominant class of its cells (any furniture cell wins). -1 everywhere
    (ignored by a loss) without a grid.
    """
    if not grid_hex:
        return np.full((side, side), -1, np.int64)
    if GRID % side:
        raise NavmemError(f"aux_semantic_weight: the token grid side {side} does not divide the label grid {GRID}")
    grid = np.frombuffer(bytes.fromhex(grid_hex), np.uint8).astype(np.int64).reshape(GRID, GRID)
    k = GRID // side
    blocks = grid.reshape(side, k, side, k).transpose(0, 2, 1, 3).reshape(side * side, k * k)
    counts = _counts(np.repeat(np.arange(side * side), k * k), blocks.ravel(), side * side)
    return dominant_classes(counts, 1).reshape(side, side)
