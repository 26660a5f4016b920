"""Replanning only when the map changes near the path: when an earlier cost field still gives the same plan.

`OccupancyMap.plan` runs fast marching from the agent's cell over the known crop of its map
(`navmem.sim.map_planning`) at every step, although most steps change the map only far from the
path, and a turn in place leaves the agent on its cell. This module decides, exactly, when the
field of an earlier call still answers the new one.

Why it is exact: fast marching accepts cells in order of cost, and a cell's cost is computed only
from neighbours accepted before it. Take the cells that changed between the two calls (a cell
whose passability differs, or, planning through unknown space, whose speed does: unknown against
free; a passable cell entering or leaving the crop counts too) and let ``bound`` be the lowest
old cost in their 3x3 neighbourhoods. Until the march first accepts a neighbour of a changed cell,
which happens at a cost of at least ``bound``, the new march repeats the old one step for step, so
every cell whose old cost is below ``bound`` keeps it bit for bit, and every other cell's new cost
is at least ``bound``. A plan to a target whose old cost is below ``bound`` is therefore the same
plan: the nearest target is the same cell (nothing can become cheaper than it; ties resolve in
the same row-major order, which a crop shift preserves), and the steepest descent from it reads
only cells cheaper than it plus neighbours that are at least ``bound`` before and after.

The field's source is the agent's cell, so a field is only ever reused from that same cell:
after a turn in place, a bump, or a second plan in the same step (the agent's distance check and
its step, or a plan and its fallback towards unknown space).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from navmem.sim.map_planning import CostField


@dataclass(frozen=True)
class FieldInputs:
    """What a cost field is computed from: the crop (map slices), its masks and the agent's cell.

    `passable` and `slow` (None when unknown cells are not allowed) are crop-sized; `agent` is in
    map indices.
    """

    rs: slice
    cs: slice
    passable: np.ndarray
    slow: np.ndarray | None
    agent: tuple[int, int]


def _in_union(values: np.ndarray, rs: slice, cs: slice, union: tuple[slice, slice], fill: float | bool) -> np.ndarray:
    """`values` (a crop at rs, cs) placed in the union window, `fill` elsewhere."""
    ur, uc = union
    out = np.full((ur.stop - ur.start, uc.stop - uc.start), fill, dtype=values.dtype)
    out[rs.start - ur.start: rs.stop - ur.start, cs.start - uc.start: cs.stop - uc.start] = values
    return out


def reuse_bound(old: FieldInputs, field: CostField, new: FieldInputs) -> float:
    """The cost below which `field` (computed from `old`) equals the field of `new`; -inf for another agent cell."""
    if old.agent != new.agent or (old.slow is None) != (new.slow is None):
        return -np.inf
    same_crop = old.rs == new.rs and old.cs == new.cs
    if same_crop:
        union = (old.rs, old.cs)
        old_pass, new_pass = old.passable, new.passable
    else:
        union = (slice(min(old.rs.start, new.rs.start), max(old.rs.stop, new.rs.stop)),
                 slice(min(old.cs.start, new.cs.start), max(old.cs.stop, new.cs.stop)))  # fmt: skip
        old_pass = _in_union(old.passable, old.rs, old.cs, union, False)
        new_pass = _in_union(new.passable, new.rs, new.cs, union, False)
    changed = old_pass != new_pass
    if old.slow is not None and new.slow is not None:
        if same_crop:
            old_slow, new_slow = old.slow, new.slow
        else:
            old_slow = _in_union(old.slow, old.rs, old.cs, union, False)
            new_slow = _in_union(new.slow, new.rs, new.cs, union, False)
        changed |= old_pass & new_pass & (old_slow != new_slow)
    if not changed.any():
        return np.inf
    near = ndimage.binary_dilation(changed, structure=np.ones((3, 3), dtype=bool))
    cost = field.cost if same_crop else _in_union(field.cost, old.rs, old.cs, union, np.inf)
    return float(cost[near].min())


class FieldMemo:
    """The last cost field of each planning mode, kept to be reused while it still gives the same plan."""

    def __init__(self) -> None:
        """Empty: the first plan of every mode computes its field."""
        self._last: dict[object, tuple[FieldInputs, CostField]] = {}

    def clear(self) -> None:
        """Forget every kept field."""
        self._last = {}

    def reusable(self, key: object, inputs: FieldInputs) -> tuple[CostField | None, float]:
        """The kept field of `key` and the cost below which it still holds for `inputs` (None, -inf if none)."""
        kept = self._last.get(key)
        if kept is None:
            return None, -np.inf
        old, field = kept
        return field, reuse_bound(old, field, inputs)

    def store(self, key: object, inputs: FieldInputs, field: CostField) -> None:
        """Keep `field`, computed from `inputs`, as the latest of `key`."""
        self._last[key] = (inputs, field)
