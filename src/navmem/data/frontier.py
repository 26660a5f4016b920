"""OVON-style frontier-subgoal data (seed 000, "Task-Aligned End-to-End Training"; MTU3D's recipe).

One episode: a goal (`tasks/goals.py`: OVON category, GOAT description or goal image), a start pose
on the largest navigable island at a geodesic distance in [min_distance, max_distance] from the
nearest target, from which no target is in view. The agent then explores:

1. **Map.** An occupancy map of explored and unexplored space built from depth and pose
   (`sim/occupancy.OccupancyMap`). The episode opens with a full turn in place (`initial_spin`),
   as exploration agents do, so the first decision sees frontiers all around.
2. **Frontiers.** Traversable map cells next to unknown ones (`OccupancyMap.frontiers`), grouped
   into 8-connected clusters; each cluster is represented by its cell nearest to the cluster's
   centroid, snapped onto the simulator's navigable grid. Frontiers closer to the agent than
   `min_frontier_distance` (geodesic) are skipped: walking there teaches nothing.
3. **Label.** At each decision point the label is the next sub-goal. Once a target has been seen
   (a frame whose semantic observation shows it on at least `min_target_fraction` of its pixels)
   it is that target's snapped navigable point. Before that, every frontier f gets the cost
   dist_g(agent, f) + dist_g(f, nearest target) on the simulator's true grid; with probability
   `p_best` the least-cost frontier is chosen, otherwise one of the others uniformly.
4. **Walk.** The shortest-path follower walks towards the sub-goal, every step recorded with its
   pose, action and frame, until it arrives (`subgoal_radius`), `decision_interval` steps pass, or a
   target comes into view; then the next decision. Walking to the target ends at `success_radius`
   (seed 000: success is stopping within 1 m) with a STOP. A frontier the follower will not walk to
   (it stops at once) yields no sample and is not offered again; three such refusals in a row end
   the episode ("stuck").

A sample is one decision: the instruction, the (pose, frame) history so far (`memory_frames`: every
step's frame up to and including the decision step), and the answer `format_answer(kind, x, y)` in
the navigator's map frame (`models/prompt.py`: x = world x, y = world z). `extra_json` records the
decision step, whether the chosen frontier was the least-cost one, the frontiers and all their costs.
An image goal's picture is frame 0 of its episode (`goal_image_frame`); the steps' frames follow.

`Explorer` is shared with the lifelong pipeline (`data/lifelong.py`), which keeps one across sub-tasks.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import asdict, dataclass, field

import numpy as np

from navmem.data.store.shard import Shard
from navmem.errors import NavmemError
from navmem.policies.coordinates import format_answer, world_to_map
from navmem.scene.house import scene_seed
from navmem.scene.splits import split_of
from navmem.sim.base import Action, AgentState, Observation, SimConfig, Simulator
from navmem.sim.follower import ShortestPathFollower
from navmem.sim.occupancy import MapConfig, OccupancyMap
from navmem.tasks.goals import GOAL_KINDS, ExplorationGoal, goal_candidates, pick_goal

Vec3 = tuple[float, float, float]
FRONTIER_SNAP = 0.3  # metres: a map frontier cell must lie this close to the true navigable grid


@dataclass(frozen=True)
class FrontierConfig:
    """Settings of the frontier-subgoal pipeline (saved into every episode's info)."""

    seed: int = 0
    episodes_per_house: int = 4
    decision_interval: int = 10  # steps walked towards one sub-goal before deciding again
    p_best: float = 0.8  # probability of labelling the least-cost frontier
    max_steps: int = 300  # per episode, the initial spin included
    size: int = 64  # frame width (and height, unless `height` is set); the simulator must render at this size
    goal_kinds: tuple[str, ...] = GOAL_KINDS  # drawn round-robin, episode by episode
    min_distance: float = 3.0  # start to nearest target, geodesic metres
    max_distance: float = 15.0
    subgoal_radius: float = 0.5  # a frontier counts as reached this close
    success_radius: float = 1.0  # the target counts as reached this close
    min_frontier_distance: float = 0.75  # skip frontiers nearer than this to the agent
    min_target_fraction: float = 0.004  # of a frame's pixels, for a target to count as seen
    min_image_fraction: float = 0.02  # of the goal image's pixels
    initial_spin: bool = True
    attempts_per_episode: int = 20  # start poses tried per episode before giving it up
    map_cell: float = 0.05
    height: int = 0  # frame height when not square (e.g. size=352, height=400: 720x640's aspect); 0 = size
    current_views: int = 0  # views all around rendered at each decision (released code: 4, 90 deg apart); 0 = none

    def sim_config(self) -> SimConfig:
        """The simulator settings frames are rendered with (`size` wide, `height` or `size` tall)."""
        return SimConfig(width=self.size, height=self.height or self.size)

    def __post_init__(self) -> None:
        check_exploration_settings(self, steps="max_steps", attempts="attempts_per_episode")
        if self.episodes_per_house < 1:
            raise NavmemError(f"frontier config: episodes_per_house must be >= 1, got {self.episodes_per_house}")
        if not (math.isfinite(self.min_distance) and math.isfinite(self.max_distance)
                and 0.0 <= self.min_distance <= self.max_distance):
            raise NavmemError(f"frontier config: need 0 <= min_distance <= max_distance (finite), got "
                              f"{self.min_distance}, {self.max_distance}")


def check_exploration_settings(config: object, steps: str, attempts: str) -> None:
    """NavmemError naming the first exploration setting of `config` under which no sample could be made.

    `steps` and `attempts` name the config's step-cap and attempt-budget fields (they differ between
    the frontier and lifelong configs); the other fields are shared.
    """
    name = type(config).__name__
    p_best, kinds = getattr(config, "p_best"), tuple(getattr(config, "goal_kinds"))
    if not (math.isfinite(p_best) and 0.0 <= p_best <= 1.0):
        raise NavmemError(f"{name}: p_best must lie in [0, 1], got {p_best}")
    if not kinds or any(k not in GOAL_KINDS for k in kinds):
        raise NavmemError(f"{name}: goal_kinds {kinds!r} must be a non-empty subset of {GOAL_KINDS}")
    budgets = (("decision_interval", "steps between decisions"), (steps, "the step cap: no step, no decision"),
               (attempts, "the attempt budget"))
    for field_name, what in budgets:
        value = getattr(config, field_name)
        if value < 1:
            raise NavmemError(f"{name}: {field_name} must be >= 1 ({what}), got {value}")
    views = getattr(config, "current_views", 0)
    if not 0 <= views <= 12:
        raise NavmemError(f"{name}: current_views must lie in 0..12 (4: the released code's 90-degree views), got {views}")
    cell = getattr(config, "map_cell")
    if not (math.isfinite(cell) and 0.0 < cell <= 1.0):
        raise NavmemError(f"{name}: map_cell must lie in (0, 1] metres, got {cell}")
    for field_name in ("size", "height"):
        size = getattr(config, field_name, 0)
        if not (8 <= size <= 4096 or (field_name == "height" and size == 0)):
            raise NavmemError(f"{name}: {field_name} must lie in 8..4096 pixels, got {size}")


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


def sample_start(sim: Simulator, goal: ExplorationGoal, rng: np.random.Generator,
                 config: FrontierConfig) -> AgentState | str:
    """A start pose on the largest island, in distance range of the goal, with no target in view.

    "In view" covers every heading of the opening spin when there is one.
    """
    p = sim.sample_navigable(rng, island=0)  # island 0: the largest
    d = sim.geodesic_distance(p, list(goal.points))
    if not (config.min_distance <= d <= config.max_distance):
        return "start out of range"
    state = AgentState(p, float(rng.uniform(-math.pi, math.pi)))
    # With the opening spin the agent sees all around, so no heading may show a target.
    turns = int(round(360.0 / sim.config.turn_deg)) if config.initial_spin else 1
    for k in range(turns):
        view = AgentState(p, state.heading + k * math.radians(sim.config.turn_deg))
        sem = sim.set_state(view).semantic
        min_px = max(1, int(math.ceil(config.min_target_fraction * sem.size)))
        if any(np.count_nonzero(sem == i) >= min_px for i in goal.object_ids):
            return "target visible at start"
    return state


def check_simulator(sim: Simulator, width: int, height: int | None = None) -> None:
    """NavmemError unless the simulator renders frames `width` wide and `height` (default: `width`) tall."""
    height = width if not height else height
    if sim.config.width != width or sim.config.height != height:
        asked = f"size={width}" + (f", height={height}" if height != width else "")
        raise NavmemError(f"the simulator renders {sim.config.width}x{sim.config.height} frames but the config "
                          f"asks for {asked}: build it with SimConfig(width={width}, height={height})")


def start_shard(scene_id: str, seed: int, size: int, sim: Simulator,
                height: int = 0) -> tuple[np.random.Generator, Shard, dict]:
    """What every exploration pipeline's shard begins with: the simulator checked and on the scene,
    the scene's own RNG (seeded by the config seed and the scene, so shards are independent of each
    other and of the order they run in), an empty shard and the scene's goal candidates."""
    check_simulator(sim, size, height)
    rng = np.random.default_rng([int(seed), scene_seed(scene_id)])
    sim.load_scene(scene_id)
    return rng, Shard(scene_id=scene_id), goal_candidates(sim)


def explore_episode(explorer: Explorer, goal: ExplorationGoal, rng: np.random.Generator, config: FrontierConfig,
                    step_limit: int, always_frontier: bool = False) -> tuple[list[SubgoalDecision], str]:
    """Explore towards `goal` until it is reached or `step_limit` steps; the decisions and how it ended.

    With `always_frontier`, a target decision also carries the frontier choice it overrides
    (`SubgoalDecision.fallback`), for samples whose memory window no longer shows the target.
    """
    decisions: list[SubgoalDecision] = []
    idle = 0
    while explorer.t < step_limit:
        decision = explorer.target_decision(goal)
        if decision is None or always_frontier:
            frontier = explorer.frontier_decision(goal, rng)
            if decision is None:
                decision = frontier
            else:
                decision.fallback = frontier
        if decision is None:
            return decisions, "no frontier"
        if config.current_views:
            explorer.look_around(config.current_views)
        budget = min(config.decision_interval, step_limit - explorer.t)
        if decision.kind == "target":
            end = explorer.walk(decision.point, config.success_radius, budget)
        else:
            end = explorer.walk(decision.point, config.subgoal_radius, budget, watch=goal.object_ids)
        moved = explorer.t > decision.step
        if not moved and decision.kind == "frontier":
            explorer.refused.append(decision.point)  # offer something else next time
        if moved or decision.kind == "target":
            decisions.append(decision)
        if decision.kind == "target" and end in ("reached", "stopped"):
            explorer.actions[-1] = int(Action.STOP)
            return decisions, "success" if end == "reached" else "stuck"
        idle = 0 if moved else idle + 1
        if idle >= 3:  # the follower refuses every sub-goal offered: nothing more to learn here
            return decisions, "stuck"
    return decisions, "step limit"


def sample_row(episode_id: str, index: int, pipeline: str, goal: ExplorationGoal, decision: SubgoalDecision,
               memory: list[int], target_action: int, goal_image_frame: int, extra: dict) -> dict:
    """One `samples` row for a decision (see `navmem.data.store.shard`)."""
    x, y = world_to_map(decision.point)
    return {
        "sample_id": f"{episode_id}_{index:04d}",
        "episode_id": episode_id,
        "pipeline": pipeline,
        "instruction": goal.instruction,
        "goal_kind": goal.kind,
        "goal_category": goal.category,
        "answer": format_answer(decision.kind, x, y),
        "answer_kind": decision.kind,
        "answer_x": x,
        "answer_y": y,
        "memory_frames": list(memory),
        "target_action": int(target_action),
        "goal_image_frame": int(goal_image_frame),
        "extra_json": json.dumps({**decision.extra(), **extra}, sort_keys=True),
    }


def step_rows(episode_id: str, explorer: Explorer) -> list[dict]:
    """The `steps` rows of an explorer's whole trajectory."""
    return [
        {"episode_id": episode_id, "step_index": t, "x": float(s.position[0]), "y": float(s.position[1]),
         "z": float(s.position[2]), "heading": float(s.heading), "action": int(explorer.actions[t]),
         "frame_index": int(explorer.step_frames[t])}
        for t, s in enumerate(explorer.poses)
    ]


def generate_shard(scene_id: str, config: FrontierConfig, sim: Simulator) -> Shard:
    """Frontier-subgoal episodes and samples for one scene (module doc); deterministic in its arguments."""
    rng, shard, candidates = start_shard(scene_id, config.seed, config.size, sim, config.height)
    used: set[int] = set()
    settings = {"name": "frontier", **asdict(config)}
    for k in range(config.episodes_per_house):
        kind = config.goal_kinds[k % len(config.goal_kinds)]
        found = _find_episode(sim, kind, candidates, rng, used, config, shard.rejected)
        if found is None:
            shard.rejected["no episode found"] += 1
            continue
        goal, start = found
        explorer = Explorer(sim, start, config, images=() if goal.image is None else (goal.image.frame,))
        image_frame = -1 if goal.image is None else 0
        if config.initial_spin:
            explorer.spin()
        # always_frontier: a target decision also records the frontiers in view (listed in prompts)
        decisions, outcome = explore_episode(explorer, goal, rng, config, config.max_steps, always_frontier=True)
        if not decisions:
            shard.rejected[f"no decision ({outcome})"] += 1
            continue
        used.update(goal.object_ids)
        episode_id = f"{scene_id}_frontier_{k:04d}"
        for i, d in enumerate(decisions):
            memory = explorer.step_frames[: d.step + 1]
            shard.samples.append(sample_row(episode_id, i, "frontier", goal, d, memory, explorer.actions[d.step],
                                            image_frame, {"goal_object_ids": list(goal.object_ids),
                                                          **explorer.views_extra(d.step)}))
        shard.steps.extend(step_rows(episode_id, explorer))
        shard.frames[episode_id] = np.stack(explorer.frames)
        info = {"goal": goal.to_info(), "outcome": outcome, "start": [*start.position, start.heading],
                "goal_image_frame": image_frame, "decisions": len(decisions),
                "kinds": dict(Counter(d.kind for d in decisions)), "config": settings}
        shard.episodes.append({
            "episode_id": episode_id, "scene_id": scene_id,
            "split": split_of(scene_id), "pipeline": "frontier", "instruction": goal.instruction,
            "num_steps": len(explorer.poses), "info_json": json.dumps(info, sort_keys=True),
        })
    return shard


def _find_episode(sim: Simulator, kind: str, candidates: dict[int, Vec3], rng: np.random.Generator, used: set[int],
                  config: FrontierConfig, rejected: Counter) -> tuple[ExplorationGoal, AgentState] | None:
    """A goal of `kind` and a valid start for it, within the attempt budget; reasons go to `rejected`."""
    for _ in range(config.attempts_per_episode):
        goal = pick_goal(sim, kind, candidates, rng, used, config.min_image_fraction)
        if isinstance(goal, str):
            rejected[f"goal: {goal}"] += 1
            continue
        start = sample_start(sim, goal, rng, config)
        if isinstance(start, str):
            rejected[start] += 1
            continue
        return goal, start
    return None
