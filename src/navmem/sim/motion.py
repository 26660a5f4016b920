"""Habitat-like discrete motion on a navigation grid.

MOVE_FORWARD moves `forward_step` metres along the heading; TURN_LEFT / TURN_RIGHT add / subtract
`turn_deg` (TURN_LEFT increases the heading, see `sim/base.py`); STOP does nothing.

A blocked move slides along the obstacle as Habitat's `try_step` does: the agent ends at the
navigable point nearest to where it meant to go (one lookup in the grid's nearest-navigable
index), provided the straight segment there crosses no obstacle; otherwise it stays put. A
move counts as a collision whenever it ends anywhere but its intended end point. Everything
is a few array lookups: no geometry loops, so a step costs far less than a rendered frame.
"""

from __future__ import annotations

import math

import numpy as np

from navmem.sim.base import Action, AgentState, wrap_heading
from navmem.sim.navgrid import NavGrid

_COLLISION_TOL = 1e-4  # metres: an end point this close to the intended one is not a collision


class MotionModel:
    """Applies discrete actions to agent states on one navigation grid."""

    def __init__(self, navgrid: NavGrid, forward_step: float = 0.25, turn_deg: float = 15.0) -> None:
        """Motion with the given step length (m) and turn angle (degrees)."""
        self.navgrid = navgrid
        self.forward_step = float(forward_step)
        self.turn = math.radians(turn_deg)
        # Segment checks sample at half-cell spacing: enough that no blocked cell is stepped over.
        self._samples = np.linspace(0.0, 1.0, int(math.ceil(self.forward_step / (navgrid.cell / 2))) + 1)

    def step(self, state: AgentState, action: Action) -> tuple[AgentState, bool]:
        """The state after `action`, and whether the move collided."""
        if action == Action.TURN_LEFT:
            return AgentState(state.position, wrap_heading(state.heading + self.turn)), False
        if action == Action.TURN_RIGHT:
            return AgentState(state.position, wrap_heading(state.heading - self.turn)), False
        if action != Action.MOVE_FORWARD:
            return state, False
        x, y, z = state.position
        end, collided = self.forward_many(x, z, np.array([state.heading]))
        return AgentState((float(end[0, 0]), y, float(end[0, 1])), state.heading), bool(collided[0])

    def try_step(self, x: float, z: float, tx: float, tz: float) -> tuple[tuple[float, float], bool]:
        """Move from (x, z) towards (tx, tz) with sliding; the end point and whether it collided."""
        ends, collided = self._resolve(x, z, np.array([[tx, tz]]))
        return (float(ends[0, 0]), float(ends[0, 1])), bool(collided[0])

    def forward_many(self, x: float, z: float, headings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End points (N, 2) and collision flags (N,) of one forward step from (x, z) at each heading."""
        headings = np.asarray(headings, dtype=float)
        targets = np.stack(
            [x - self.forward_step * np.sin(headings), z - self.forward_step * np.cos(headings)], axis=1
        )
        return self._resolve(x, z, targets)

    def _resolve(self, x: float, z: float, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        clear = self._clear(x, z, targets)
        ends = targets.copy()
        blocked = np.flatnonzero(~clear)
        for i in blocked:  # only blocked moves (rare) pay for a snap
            snapped = self.navgrid.snap_xz(float(targets[i, 0]), float(targets[i, 1]))
            ends[i] = snapped if snapped is not None else (x, z)
        if blocked.size:
            slid_ok = self._clear(x, z, ends[blocked])
            ends[blocked[~slid_ok]] = (x, z)  # the slide would cross an obstacle: stay put
        collided = np.hypot(ends[:, 0] - targets[:, 0], ends[:, 1] - targets[:, 1]) > _COLLISION_TOL
        return ends, collided

    def _clear(self, x: float, z: float, targets: np.ndarray) -> np.ndarray:
        """Per target, whether the segment from (x, z) to it lies on navigable cells."""
        t = self._samples[None, :]
        xs = x + t * (targets[:, :1] - x)
        zs = z + t * (targets[:, 1:2] - z)
        return self.navgrid.navigable_xz(xs, zs).all(axis=1)
