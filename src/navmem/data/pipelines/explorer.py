"""The exploring agent of the frontier and lifelong pipelines: it maps, records every step, and walks with the follower.

`Explorer` builds an occupancy map from depth and pose (`navmem.sim.occupancy.OccupancyMap`), finds
frontier clusters snapped onto the simulator's navigable grid (within `FRONTIER_SNAP`), ranks them
by geodesic cost to the goal, and walks the shortest-path follower towards the chosen sub-goal,
recording pose, action and frame of every step; `SubgoalDecision` is one decision and its frontier
bookkeeping (`navmem.data.pipelines.frontier` module doc).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from navmem.data.pipelines.frontier_config import FrontierConfig
from navmem.policies.coordinates import world_to_map
from navmem.sim.base import Action, AgentState, Observation, Simulator
from navmem.sim.follower import ShortestPathFollower
from navmem.sim.occupancy import MapConfig, OccupancyMap
from navmem.tasks.goals import ExplorationGoal

Vec3 = tuple[float, float, float]
FRONTIER_SNAP = 0.3  # metres: a map frontier cell must lie this close to the true navigable grid


@dataclass
class SubgoalDecision:
    """One decision: the chosen sub-goal and the frontier bookkeeping behind it."""

    step: int  # index of the step the decision is taken at
    kind: str  # "frontier" or "target"
    point: Vec3
    target_id: int | None = None  # the target instance (kind "target")
    seen_step: int | None = None  # the last step that showed it
    frontiers: list[tuple[float, float]] = field(default_factory=list)  # map (x, y) of every frontier
    agent_costs: list[float] = field(default_factory=list)
    target_costs: list[float] = field(default_factory=list)
    chosen: int = -1  # index into frontiers
    best: int = -1
    drew_best: bool = False
    fallback: SubgoalDecision | None = None  # the frontier choice at a target decision (`always_frontier`)

    @property
    def costs(self) -> list[float]:
        """Total cost of every frontier: agent to frontier plus frontier to the nearest target."""
        return [a + b for a, b in zip(self.agent_costs, self.target_costs)]

    def extra(self) -> dict:
        """The decision as JSON-ready extras of a sample."""
        out: dict = {"decision_step": self.step, "frontiers": [list(f) for f in self.frontiers],
                     "costs": self.costs, "agent_costs": self.agent_costs, "target_costs": self.target_costs,
                     "chosen": self.chosen, "best": self.best, "drew_best": self.drew_best,
                     "is_best": self.kind == "frontier" and self.chosen == self.best}
        if self.kind == "target":
            out.update(target_object_id=self.target_id, seen_step=self.seen_step)
        if self.fallback is not None:  # the frontiers in view when the target was chosen instead
            out.update(fallback_frontiers=[list(f) for f in self.fallback.frontiers],
                       fallback_agent_costs=self.fallback.agent_costs)
        return out


class Explorer:
    """An agent that maps, records every step, and walks with the follower (module doc)."""

    def __init__(self, sim: Simulator, start: AgentState, config: FrontierConfig,
                 images: tuple[np.ndarray, ...] = ()) -> None:
        """Store `images` (goal images) as the first frames, place the agent at `start`, observe, map."""
        self.sim, self.config = sim, config
        self.follower = ShortestPathFollower(sim)
        self.map = OccupancyMap(start.position, sim.config, MapConfig(cell=config.map_cell))
        self.poses: list[AgentState] = []
        self.actions: list[int] = []
        self.frames: list[np.ndarray] = []  # every frame of the episode: goal images and steps
        self.step_frames: list[int] = []  # frame index of each step
        self.sightings: dict[int, list[int]] = {}  # instance id -> steps that showed it enough
        self.refused: list[Vec3] = []  # frontier points the follower would not walk to
        self.views: dict[int, list[tuple[int, float]]] = {}  # decision step -> (frame index, heading) all around
        self._min_px = 1
        for image in images:
            self.add_image(image)
        self._observe(sim.set_state(start))

    @property
    def t(self) -> int:
        """Index of the current step."""
        return len(self.poses) - 1

    @property
    def state(self) -> AgentState:
        """The agent's current state."""
        return self.poses[-1]

    def add_image(self, frame: np.ndarray) -> int:
        """Store a frame that is not a step (a goal image); returns its frame index."""
        self.frames.append(frame)
        return len(self.frames) - 1

    def _observe(self, obs: Observation) -> None:
        self.poses.append(obs.state)
        self.actions.append(-1)
        self.step_frames.append(self.add_image(obs.rgb.copy()))
        self.map.integrate(obs.depth, obs.state)
        sem = obs.semantic
        self._min_px = max(1, int(math.ceil(self.config.min_target_fraction * sem.size)))
        ids, counts = np.unique(sem[sem >= 0], return_counts=True)
        for i, c in zip(ids, counts):
            if c >= self._min_px:
                self.sightings.setdefault(int(i), []).append(self.t)

    def look_around(self, n: int) -> list[tuple[int, float]]:
        """The n views all around the current pose, 360/n degrees apart, as (frame index, heading).

        View 0 is the current step's own frame; the others are rendered in place without a step (as
        the released code's turn in place, without spending the trajectory's steps on it).
        """
        if self.t in self.views:
            return self.views[self.t]
        here = self.state
        out = [(self.step_frames[self.t], float(here.heading))]
        for k in range(1, n):
            heading = float(math.remainder(here.heading + 2.0 * math.pi * k / n, 2.0 * math.pi))
            out.append((self.add_image(self.sim.set_state(AgentState(here.position, heading)).rgb.copy()), heading))
        self.sim.set_state(here)
        self.views[self.t] = out
        return out

    def views_extra(self, step: int) -> dict:
        """A sample's record of the views of its decision step (none when none were rendered)."""
        views = self.views.get(step)
        return {} if views is None else {"current_views": [[int(f), h] for f, h in views]}

    def act(self, action: Action) -> None:
        """Take `action` from the current step and record the new step."""
        if self.sim.state() != self.state:  # someone teleported the simulator (a goal image was rendered)
            self.sim.set_state(self.state)
        self.actions[-1] = int(action)
        self._observe(self.sim.step(action))

    def spin(self) -> None:
        """Turn once around in place (the opening look-around)."""
        turns = int(round(360.0 / self.sim.config.turn_deg))
        for _ in range(turns):
            self.act(Action.TURN_LEFT)

    def last_seen(self, ids: tuple[int, ...], since: int = 0) -> dict[int, int]:
        """Target id -> the last step (>= since) that showed it."""
        out = {}
        for i in ids:
            steps = [s for s in self.sightings.get(i, []) if s >= since]
            if steps:
                out[i] = steps[-1]
        return out

    def frontier_points(self) -> list[Vec3]:
        """One navigable point per frontier cluster (module doc, rule 2), in a fixed order."""
        sim, y = self.sim, self.state.position[1]  # frontiers lie on the agent's own floor
        island = sim.island_of(self.state.position)
        points: list[Vec3] = []
        for x, z in self.map.frontier_centres():
            p = sim.snap((x, y, z), FRONTIER_SNAP)
            if p is not None and sim.island_of(p) == island and not any(
                    math.hypot(p[0] - q[0], p[2] - q[2]) < self.config.subgoal_radius for q in self.refused):
                points.append(p)
        return points

    def frontier_decision(self, goal: ExplorationGoal, rng: np.random.Generator) -> SubgoalDecision | None:
        """Choose a frontier (rule 3): least-cost with probability p_best, else another uniformly."""
        points = self.frontier_points()
        if not points:
            return None
        to_agent = self.sim.geodesic_distances(points, self.state.position)
        to_target = self.sim.geodesic_distances(points, list(goal.points))
        keep = np.isfinite(to_agent) & np.isfinite(to_target) & (to_agent >= self.config.min_frontier_distance)
        if not keep.any():
            return None
        idx = np.flatnonzero(keep)
        agent_costs, target_costs = to_agent[idx], to_target[idx]
        costs = agent_costs + target_costs
        best = int(np.argmin(costs))
        drew_best = bool(rng.random() < self.config.p_best)
        if drew_best or len(idx) == 1:
            chosen = best
        else:
            others = [j for j in range(len(idx)) if j != best]
            chosen = others[int(rng.integers(len(others)))]
        kept = [points[j] for j in idx]
        return SubgoalDecision(
            step=self.t, kind="frontier", point=kept[chosen],
            frontiers=[world_to_map(p) for p in kept],
            agent_costs=[float(c) for c in agent_costs], target_costs=[float(c) for c in target_costs],
            chosen=chosen, best=best, drew_best=drew_best,
        )

    def target_decision(self, goal: ExplorationGoal, since: int = 0) -> SubgoalDecision | None:
        """The target as sub-goal if one was seen at a step >= since: the nearest seen one (geodesic)."""
        seen = self.last_seen(goal.object_ids, since)
        if not seen:
            return None
        ids = sorted(seen)
        pts = [goal.point_of(i) for i in ids]
        d = self.sim.geodesic_distances(pts, self.state.position)
        k = int(np.argmin(d))
        return SubgoalDecision(step=self.t, kind="target", point=pts[k], target_id=ids[k], seen_step=seen[ids[k]])

    def walk(self, point: Vec3, radius: float, limit: int, watch: tuple[int, ...] = ()) -> str:
        """Follow towards `point` for at most `limit` steps: 'reached', 'stopped', 'sighted' or 'limit'.

        'sighted': one of the `watch` instances came into view for the first time.
        """
        for _ in range(limit):
            action = self.follower.next_action(self.state, point, radius)
            if action == Action.STOP:
                d = self.sim.geodesic_distance(self.state.position, point)
                return "reached" if d <= radius else "stopped"
            before = {i for i in watch if i in self.sightings}
            self.act(action)
            if any(i in self.sightings and i not in before for i in watch):
                return "sighted"
        return "limit"
