"""The compressed-memory agent's local planner: how it walks to the point the model named, or explores.

With a simulator (any `Simulator`) and ``planner`` "auto" or "follower", the shortest-path follower
(`sim/follower.py`) walks to the snapped point; without one, or with ``planner="map"``, fast
marching over the agent's own occupancy map (`navmem.sim.occupancy`), built from depth and pose
only. A point beyond the mapped area is approached through the map's frontier nearest to it until
a path to it exists; with no point to go to, the agent explores the nearest frontier.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from navmem.sim.occupancy import OccupancyMap
from navmem.agents.vlm_config import Planner, VLMAgentConfig
from navmem.errors import NavmemError
from navmem.sim.base import Action, AgentState, Simulator
from navmem.sim.follower import ShortestPathFollower

Vec3 = tuple[float, float, float]


def xz_distance(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """Distance on the floor (x, z) between two world points."""
    return math.hypot(a[0] - b[0], a[2] - b[2])


class LocalPlanner:
    """The follower or the agent's own map, walking to world points (module doc)."""

    def __init__(self, sim: Simulator | None, config: VLMAgentConfig, stats: dict[str, Any]) -> None:
        """`stats` is the agent's counters (this adds "toward_unknown"); `map` is set by the agent each episode."""
        self.sim = sim
        self.follower = None if sim is None else ShortestPathFollower(sim)
        self.config = config
        self.stats = stats
        self.map: OccupancyMap | None = None

    def uses_follower(self) -> bool:
        """Whether points are walked to by the simulator's follower (else over the agent's map)."""
        if self.config.planner is Planner.MAP:
            return False
        has = self.sim is not None
        if self.config.planner is Planner.FOLLOWER and not has:
            raise NavmemError("planner='follower' needs a simulator: build the agent with sim=...")
        return has

    def snap(self, point: Vec3) -> Vec3 | None:
        """`point` made walkable: snapped to the navmesh (follower), or kept when it lies on the map; else None."""
        if self.uses_follower():
            snapped = self.sim.snap(point, self.config.snap_distance)  # type: ignore[union-attr]
            return None if snapped is None else tuple(float(v) for v in snapped)  # type: ignore[return-value]
        assert self.map is not None
        row, col = self.map.world_to_cell(point[0], point[2])
        inside = bool(self.map.inside(np.asarray(row), np.asarray(col)))
        return point if inside else None

    def distance_to(self, state: AgentState, point: Vec3, radius: float) -> float:
        """Walking distance to the agent's own point: geodesic with the follower, else on its map
        (the straight line when that is already beyond the goal's `radius`)."""
        if self.uses_follower():
            return float(self.follower.distance(state.position, point))  # type: ignore[union-attr]
        assert self.map is not None
        straight = xz_distance(state.position, point)
        if straight > radius:
            return straight  # a path is never shorter than the straight line: skip the planning
        # the named point itself may sit in an obstacle's inflation band: measure to the reach disc
        targets = self.map.disc_targets(np.array([[point[0], point[2]]]), self.config.reach_radius)
        plan = self.map.plan(state.position, targets, allow_unknown=True, lookahead=self.config.lookahead)
        return straight if plan is None else max(plan.cost + self.config.reach_radius, straight)

    def plan(self, state: AgentState, point: Vec3) -> Action | None:
        """One step towards `point`, or None when it is reached or cannot be reached."""
        if xz_distance(state.position, point) <= self.config.reach_radius:
            return None
        if self.uses_follower():
            action = self.follower.next_action(state, point, self.config.reach_radius)  # type: ignore[union-attr]
            return None if action == Action.STOP else action
        assert self.map is not None
        targets = self.map.disc_targets(np.array([[point[0], point[2]]]), self.config.reach_radius)
        wp = self.map_waypoint(state, targets, allow_unknown=True)
        if wp is None:
            wp = self.toward_unknown(state, point)
        return None if wp is None else self.steer(state, wp)

    def toward_unknown(self, state: AgentState, point: Vec3) -> tuple[float, float] | None:
        """Steering point towards the frontier nearest a named point the map cannot plan to yet.

        The planner only searches the known part of the map (plus a thin margin), so a point named
        further out, which the model may know from memory, has no path; walking to the map's edge
        nearest it grows the map towards it, and a later step plans the rest.
        """
        assert self.map is not None
        rows, cols = np.nonzero(self.map.frontiers())
        if rows.size == 0:
            return None
        cells = np.stack(self.map.cell_to_world(rows, cols), axis=1)  # (N, 2) world x, z
        edge = cells[np.argmin(np.sum((cells - (point[0], point[2])) ** 2, axis=1))][None]
        if math.hypot(edge[0, 0] - state.position[0], edge[0, 1] - state.position[2]) <= self.config.reach_radius:
            return None  # at the edge nearest the point and still no path: give the point up
        wp = self.map_waypoint(state, self.map.disc_targets(edge, self.config.reach_radius), allow_unknown=True)
        self.stats["toward_unknown"] += int(wp is not None)
        return wp

    def explore(self, state: AgentState) -> Action:
        """The nearest frontier of the agent's own map; turn in place when there is none yet."""
        assert self.map is not None
        wp = self.map_waypoint(state, self.map.frontiers(), allow_unknown=False)
        return Action.TURN_LEFT if wp is None else self.steer(state, wp)

    def map_waypoint(self, state: AgentState, targets: np.ndarray, allow_unknown: bool) -> tuple[float, float] | None:
        """Steering point on the map's cheapest path to `targets` (`OccupancyMap.plan`); None if unreachable."""
        assert self.map is not None
        plan = self.map.plan(state.position, targets, allow_unknown=allow_unknown, lookahead=self.config.lookahead)
        return None if plan is None else plan.waypoint

    def steer(self, state: AgentState, waypoint: tuple[float, float]) -> Action:
        """The turn or step that heads for `waypoint`."""
        dx, dz = waypoint[0] - state.position[0], waypoint[1] - state.position[2]
        if math.hypot(dx, dz) < 1e-6:
            return Action.TURN_LEFT
        want = math.atan2(-dx, -dz)  # forward is (-sin h, -cos h)
        err = math.remainder(want - state.heading, 2.0 * math.pi)
        if abs(err) <= math.radians(self.config.heading_tolerance_deg):
            return Action.MOVE_FORWARD
        return Action.TURN_LEFT if err > 0 else Action.TURN_RIGHT
