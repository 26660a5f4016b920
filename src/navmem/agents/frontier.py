"""The frontier agent: map from depth, explore frontiers, walk to the named object once seen.

`FrontierAgent` is a classical modular agent (map, frontier exploration, detection, planning) that
never reads the goal's position. Perception of *what* it sees is ground truth: the semantic
observation's instance ids are mapped to categories through the simulator's `scene_graph()`, as a
perfect object detector would. *Where* things are comes only from depth and pose (`sim/occupancy.py`).
What it looks for: on move-to episodes the category its instruction names; on the object-goal and
lifelong benchmarks the goal's category, or the one instance a description or image goal means
(`Goal.object_id`), as a perfect matcher of descriptions and images would. Its memory across the
sub-goals of a chain is a setting (`memory`): "none" (a fresh map per sub-goal), "map" (the map
is kept, the objects seen are not) or "objects" (the map and every object instance ever seen,
with its points, so a goal seen earlier is walked to at once: what perfect memory buys). A kept
map forgets the obstacles it guessed from collisions at each new sub-goal (`forget_bumps`): over a
long episode they piled up in doorways. Frontiers are taken nearest first, or at random
(`frontier_choice="random"`, committed to until reached: the random-exploration baseline).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navmem.agents.base import GoalSpec
from navmem.agents.baselines import current_goal_index, episode_rng
from navmem.errors import NavmemError
from navmem.scene.house import STRUCTURAL_CATEGORIES
from navmem.sim.base import Action, AgentState, Observation, Simulator
from navmem.sim.camera import backproject
from navmem.sim.map_planning import CostField, Plan
from navmem.sim.occupancy import MapConfig, OccupancyMap


def category_of_instruction(instruction: str) -> str:
    """The target category of a move-to instruction ("move to the coffee table." -> "coffee table")."""
    text = instruction.strip().lower().rstrip(".!")
    for prefix in ("move to the ", "go to the ", "move to ", "go to "):
        if text.startswith(prefix):
            return text[len(prefix):].strip()
    return text


@dataclass(frozen=True)
class FrontierAgentConfig:
    """Tunables of the frontier agent."""

    stop_distance: float = 1.0  # stop once the map path to the standing cell is shorter than this
    goal_search: float = 2.0  # how far from the object's centre estimate to look for a standing cell
    lookahead: float = 0.6  # metres along the planned path to the steering waypoint
    heading_tolerance_deg: float = 9.0  # move forward when the waypoint lies within this angle
    inflation: float | None = 0.25  # obstacle margin when planning (None: the map's, 0.2); 0.25 collides a third as often
    relaxed_inflation: float = 0.12  # fallback obstacle margin when the normal one leaves no path
    stuck_window: int = 8  # steps over which little progress with collisions counts as stuck
    memory: str = "map"  # across sub-goals: "none", "map" or "objects" (module doc)
    frontier_choice: str = "nearest"  # "nearest" or "random"
    map: MapConfig = MapConfig()

    def __post_init__(self) -> None:
        if self.memory not in MEMORY_MODES:
            raise NavmemError(f"frontier agent: memory must be one of {', '.join(MEMORY_MODES)}, got {self.memory!r}")
        if self.frontier_choice not in FRONTIER_CHOICES:
            raise NavmemError(f"frontier agent: frontier_choice must be one of {', '.join(FRONTIER_CHOICES)}, "
                              f"got {self.frontier_choice!r}")


MEMORY_MODES = ("none", "map", "objects")
FRONTIER_CHOICES = ("nearest", "random")


class FrontierAgent:
    """Map from depth, explore the nearest frontier, walk to the named object once seen (module doc).

    Goal estimate: the centre of the bounding box of the object's observed points, then the nearest
    known-free cell of the agent's own map where it could stand with the object in sight (the rule
    that makes a goal out of an object, A.1's snap, on the agent's map). It walks there and stops
    once its map path is shorter than `stop_distance` (capped by half the task's radius): the true goal's
    standing point may lie on a side of a large object it has not seen, so it gets close rather than
    stopping at the radius' edge. The true goal position is never read.
    """

    def __init__(self, sim: Simulator, seed: int = 0, config: FrontierAgentConfig = FrontierAgentConfig()) -> None:
        """Uses `sim.config` (intrinsics) and `sim.scene_graph()` (instance id -> category, the detector)."""
        self.sim = sim
        self.config = config
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.episode: GoalSpec | None = None
        self.map: OccupancyMap | None = None
        self._categories: dict[int, str] = {}
        self._scene_id: str | None = None
        self._subgoal = -1
        self._category = ""
        self._radius = 3.0
        self._target_id: int | None = None
        self._points = np.zeros((0, 2))
        self._recent: list[tuple[float, float, bool]] = []
        self._escape: list[Action] = []
        self._settled: tuple[float, float] | None = None  # object centre estimate when last ready to stop
        self._wanted: set[int] | None = None  # instance ids that count (None: any of `_category`)
        self._seen: dict[int, np.ndarray] = {}  # memory "objects": instance id -> its observed points
        self._frontier: tuple[int, int] | None = None  # the committed random frontier cell
        self.stats: dict[str, int] = {"steps": 0, "detections": 0, "no_plan": 0, "escapes": 0}

    # --- protocol --------------------------------------------------------------------------------
    def reset(self, episode: GoalSpec) -> None:
        """New episode: empty map centred on the start, categories of the simulator's current house."""
        self.episode = episode
        self.rng = episode_rng(self.seed, episode.episode_id)
        self.map = OccupancyMap(episode.start_position, self.sim.config, self.config.map)
        self._subgoal = -1
        self._target_id = None
        self._points = np.zeros((0, 2))
        self._recent = []
        self._escape = []
        self._settled = None
        self._wanted = None
        self._seen = {}
        self._frontier = None
        self.stats = {k: 0 for k in self.stats}

    def act(self, obs: Observation) -> Action:
        """Integrate the view, update the target, then steer along the plan (or stop)."""
        index = current_goal_index(self.episode, obs)
        assert self.map is not None
        self._refresh_categories()
        if index != self._subgoal:
            self._new_subgoal(index, obs)
        self.stats["steps"] += 1
        state = obs.state
        self.map.integrate(obs.depth, state)
        if obs.collided:
            # Something the map missed is right ahead (often a part below the camera's view): record
            # it so the plan goes around; the relaxed-margin retry keeps doorways open regardless.
            reach = self.sim.config.agent_radius + self.config.map.cell
            self.map.mark_occupied(state.position[0] - reach * math.sin(state.heading),
                                   state.position[2] - reach * math.cos(state.heading))
        self._detect(obs)
        if self._stuck(obs):
            # Pressed against something the map does not show: turn away a random amount, then step.
            self.stats["escapes"] += 1
            turn = Action.TURN_LEFT if self.rng.random() < 0.5 else Action.TURN_RIGHT
            self._escape = [turn] * int(self.rng.integers(3, 9)) + [Action.MOVE_FORWARD] * 2
        if self._escape:
            return self._escape.pop(0)
        plan = None
        # Plan with the normal safety margin; if the map boxes the agent in (surface cells seen a
        # cell too close), retry with a thinner one before giving up.
        for inflation in (self.config.inflation, self.config.relaxed_inflation):
            field = self.map.cost_field(state.position, allow_unknown=True, inflation=inflation)
            if field is None:
                return Action.STOP  # walked off the map's extent: nothing sensible left to do
            if len(self._points):
                plan, standing = self._goal_plan(field)
                # Stop well inside the success radius: the standing cell is an estimate, the radius exact.
                if plan is not None and standing and plan.cost <= min(self.config.stop_distance, self._radius / 2.0):
                    return self._look(state) or Action.STOP
                if plan is not None:
                    self._settled = None
            if plan is None:
                target = self._frontier_target(field)
                plan = None if target is None else field.plan_to(target, self.config.lookahead)
            if plan is not None:
                break
        if plan is None:
            self.stats["no_plan"] += 1
            if self.stats["no_plan"] > 48:
                return Action.STOP  # nothing reachable left to explore and the object never showed up
            return Action.TURN_LEFT  # look around: turning reveals new space
        return self._steer(state.position, state.heading, plan.waypoint)

    # --- parts -----------------------------------------------------------------------------------
    def _new_subgoal(self, index: int, obs: Observation) -> None:
        """Forget the old target; what else is forgotten is the `memory` setting."""
        assert self.episode is not None
        self._subgoal = index
        goal = self.episode.goals[index]
        if self.episode.kind == "moveto":
            self._category, self._wanted = category_of_instruction(obs.instruction or goal.instruction), None
        else:  # object-goal and lifelong tasks: the goal's category, or the one instance it means
            self._category = goal.category or category_of_instruction(obs.instruction or goal.instruction)
            self._wanted = None if goal.object_id is None else {int(goal.object_id)}
        self._radius = float(goal.radius)  # the task's success radius (part of the task, not the answer)
        self._target_id = None
        self._points = np.zeros((0, 2))
        self._frontier = None
        self.stats["no_plan"] = 0
        if self.config.memory == "none" and index > 0:
            self.map = OccupancyMap(obs.state.position, self.sim.config, self.config.map)
        elif index > 0:
            # A kept map keeps what was seen, but the obstacles guessed from collisions would pile up
            # in doorways over a long episode (a memory agent got boxed in on revisits): forget them.
            self.map.forget_bumps()
        remembered = [i for i in sorted(self._seen) if self._matches(i)]
        if remembered:  # memory "objects": a target seen before is known at once (the most observed one)
            self._target_id = max(remembered, key=lambda i: (len(self._seen[i]), -i))
            self._points = self._seen[self._target_id]
            self.stats["detections"] += 1

    def _matches(self, instance_id: int) -> bool:
        """Whether an instance is what the current sub-goal asks for."""
        if self._wanted is not None:
            return instance_id in self._wanted
        return self._categories.get(instance_id) == self._category

    def _frontier_target(self, field: CostField) -> tuple[int, int] | None:
        """The frontier cell to head for: the nearest, or a random reachable one kept until it is reached."""
        assert self.map is not None
        mask = self.map.frontiers()
        if self.config.frontier_choice == "nearest":
            return field.nearest(mask)
        keep = self._frontier
        if keep is not None and mask[keep] and np.isfinite(field.at(np.array([keep[0]]), np.array([keep[1]])))[0]:
            return keep
        rows, cols = np.nonzero(mask)
        ok = np.isfinite(field.at(rows, cols))
        if not ok.any():
            self._frontier = None
            return None
        k = int(self.rng.integers(int(ok.sum())))
        self._frontier = (int(rows[ok][k]), int(cols[ok][k]))
        return self._frontier

    def _refresh_categories(self) -> None:
        graph = self.sim.scene_graph()
        if graph.scene_id != self._scene_id:
            self._categories = graph.categories()
            self._scene_id = graph.scene_id

    def _goal_plan(self, field: CostField) -> tuple[Plan | None, bool]:
        """A plan towards the target object, and whether it leads to a standing cell in sight of it.

        The standing cell is the reachable known-free cell nearest to the centre of the observed
        points with a clear line of sight to that centre. Without one yet, the plan approaches the
        observed points (unknown cells allowed) until the map shows where to stand.
        """
        assert self.map is not None
        cx, cz = self._centre()
        own = self.map.disc_targets(self._points, 0.05)  # the object's own cells do not block sight
        cell = self.map.standing_cell(field, cx, cz, self.config.goal_search, own, self._points)
        if cell is not None:
            plan = field.plan_to(cell, self.config.lookahead)
            if plan is not None:
                return plan, True
        near = field.nearest(self.map.disc_targets(self._points, 1.0) & ~self.map.blocked())
        return (None if near is None else field.plan_to(near, self.config.lookahead)), False

    def _centre(self) -> tuple[float, float]:
        lo, hi = self._points.min(axis=0), self._points.max(axis=0)
        return float(lo[0] + hi[0]) / 2.0, float(lo[1] + hi[1]) / 2.0

    def _look(self, state: AgentState) -> Action | None:
        """Before stopping, face the object and check that its centre estimate has settled.

        At first sight an object may show only a corner at the image edge; facing it adds the rest,
        which moves the estimate (and then the standing cell). None means: settled, stop now.
        """
        cx, cz = self._centre()
        want = math.atan2(-(cx - state.position[0]), -(cz - state.position[2]))
        err = math.remainder(want - state.heading, 2.0 * math.pi)
        if abs(err) > math.radians(30.0):
            return Action.TURN_LEFT if err > 0 else Action.TURN_RIGHT
        prev, self._settled = self._settled, (cx, cz)
        if prev is not None and math.hypot(cx - prev[0], cz - prev[1]) < 0.25:
            return None
        return Action.TURN_LEFT if err > 0 else Action.TURN_RIGHT  # one more look (turn, then re-check)

    def _stuck(self, obs: Observation) -> bool:
        """True when the last few steps collided and barely moved: time for an escape manoeuvre."""
        p = obs.state.position
        self._recent = (self._recent + [(p[0], p[2], bool(obs.collided))])[-self.config.stuck_window:]
        if self._escape or len(self._recent) < self.config.stuck_window:
            return False
        xs = [r[0] for r in self._recent]
        zs = [r[1] for r in self._recent]
        hits = sum(r[2] for r in self._recent)
        moved = math.hypot(max(xs) - min(xs), max(zs) - min(zs))
        if hits >= self.config.stuck_window // 2 and moved < 0.3:
            self._recent = []
            return True
        return False

    def _detect(self, obs: Observation) -> None:
        """Find what the sub-goal asks for in the semantic view; lock onto one instance, collect its points."""
        sem = obs.semantic
        if self.config.memory == "objects":
            self._remember_objects(obs)
        if self._target_id is None:
            ids, counts = np.unique(sem[sem >= 0], return_counts=True)
            best = [(int(c), int(i)) for i, c in zip(ids, counts) if self._matches(int(i))]
            if not best:
                return
            # The most visible instance of the category: at the start view it is the only one (A.1).
            self._target_id = max(best)[1]
            self.stats["detections"] += 1
        if self.config.memory == "objects":
            self._points = self._seen.get(self._target_id, self._points)
            return
        mask = sem == self._target_id
        if mask.any():
            self._points = self._merge(self._points, self._object_points(obs, mask))

    def _object_points(self, obs: Observation, mask: np.ndarray, floor: np.ndarray | None = None) -> np.ndarray:
        """Floor (x, z) of the depth pixels in `mask`, thinned to a sample enough at map resolution.

        `floor`: the whole frame's backprojected (x, z), row-major, when the caller has it already.
        """
        if floor is None:
            floor = self._floor_points(obs)
        pts = floor[mask.ravel()]
        pts = pts[np.isfinite(pts[:, 0])]
        if len(pts) > 400:
            pts = pts[self.rng.choice(len(pts), 400, replace=False)]
        return pts

    def _floor_points(self, obs: Observation) -> np.ndarray:
        """(x, z) of every pixel of the frame, row-major (one backprojection serves every object in view)."""
        return backproject(obs.depth, obs.state, self.sim.config)[:, [0, 2]]

    def _merge(self, old: np.ndarray, new: np.ndarray) -> np.ndarray:
        """One point per map cell: the set stays as small as the object and keeps every view's part."""
        assert self.map is not None
        merged = np.concatenate([old, new])
        row, col = self.map.world_to_cell(merged[:, 0], merged[:, 1])
        _, first = np.unique(row * self.map.size + col, return_index=True)
        return merged[np.sort(first)]

    def _remember_objects(self, obs: Observation) -> None:
        """Memory "objects": add the points of every non-structural instance in view to its record."""
        sem = obs.semantic
        floor: np.ndarray | None = None
        for i in np.unique(sem[sem >= 0]):
            i = int(i)
            category = self._categories.get(i)
            if not category or category in STRUCTURAL_CATEGORIES:
                continue
            floor = self._floor_points(obs) if floor is None else floor
            points = self._object_points(obs, sem == i, floor)
            self._seen[i] = self._merge(self._seen.get(i, np.zeros((0, 2))), points)

    def _steer(self, position: tuple[float, float, float], heading: float, waypoint: tuple[float, float]) -> Action:
        """Turn towards the waypoint, or step forward once facing it."""
        dx, dz = waypoint[0] - position[0], waypoint[1] - position[2]
        if math.hypot(dx, dz) < 1e-6:
            return Action.TURN_LEFT
        want = math.atan2(-dx, -dz)  # forward = (-sin h, -cos h)
        err = math.remainder(want - heading, 2.0 * math.pi)
        if abs(err) <= math.radians(self.config.heading_tolerance_deg):
            return Action.MOVE_FORWARD
        return Action.TURN_LEFT if err > 0 else Action.TURN_RIGHT
