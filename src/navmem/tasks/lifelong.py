"""The embedded lifelong benchmark (GOAT-Bench's shape): several goals in a row in one house, no reset.

Not the lifelong *training data* (`data/pipelines/lifelong.py`, GOAT-1M's memories); this builds evaluation
episodes. One episode is `min_subtasks`..`max_subtasks` sub-tasks, each one of GOAT's goal kinds,
cycled from a random offset (`tasks/goals.py`): an object category (every instance counts), a
language description (one instance, described by the scene graph's checked facts) or an image goal
(one instance, shown in a frame rendered from a pose in its room). Success is stopping within
`success_radius` (1 m) of a target's view points (`tasks/objectnav.view_points`).

**Revisits.** The sampler walks the episode as the oracle does (the shortest-path follower to the
nearest view point of each sub-task in turn) and renders every step, noting each instance in view
(`min_target_fraction` of the frame). From the second sub-task on, with probability
`revisit_share` the next goal is an object passed or found earlier on that walk (a *revisit*, where
memory can pay off), otherwise one not yet seen (a *first visit*; for a category goal, no instance
of the category seen). When no object of the wanted side is left, the other side is taken and
counted. The flag is part of the episode (`info["subtasks"][j]["revisit"]`), so every agent is
scored on the same split.

Each sub-task starts where the previous one ended and its nearest target lies in
[`min_distance`, `max_distance`] geodesic metres from there (on the oracle's walk). The episode's
`Goal`s are the sub-tasks in order (`position`: the nearest view point from that start, where the
oracle walks; `view_points`: all of the targets'; `object_id` for description and image goals).
Image goals keep their camera pose in the episode (`image_pose`, as GOAT-Bench keeps its image goals'
poses and renders them in the simulator) and their frame in `frames/<episode_id>_<j>.png`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from navmem.episode import Episode, Goal, save_episodes
from navmem.errors import NavmemError
from navmem.files import write_png
from navmem.scene.house import scene_seed
from navmem.scene.splits import as_scene_ids, split_of
from navmem.sim.base import (
    AgentState,
    Simulator,
    SimulatorFactory,
    heading_to_quaternion,
)
from navmem.sim.follower import ShortestPathFollower
from navmem.tasks.goals import GOAL_KINDS, IMAGE_INSTRUCTION, category_instruction, describe_object, render_goal_image
from navmem.tasks.objectnav import (
    CategoryTargets,
    ObjectNavConfig,
    category_targets,
    visible_ids,
)
from navmem.tasks.sampling import SceneReport, scenes_with_simulator

Vec3 = tuple[float, float, float]

MAX_SUBTASKS = 50
MAX_PER_HOUSE = 1000
TASK_TAG = 3  # mixed into each house's seed (objectnav uses 2)


@dataclass(frozen=True)
class LifelongTaskConfig:
    """Settings of the lifelong benchmark sampler (saved into every episode's info)."""

    size: int = 128
    min_subtasks: int = 5
    max_subtasks: int = 10
    goal_kinds: tuple[str, ...] = GOAL_KINDS
    revisit_share: float = 0.4  # of the sub-tasks after the first
    success_radius: float = 1.0
    min_distance: float = 2.0  # from where the previous sub-task ended to the nearest new target
    max_distance: float = 30.0
    min_target_fraction: float = 0.004
    min_image_fraction: float = 0.02  # of the goal image's pixels that show the object
    attempts_per_subtask: int = 20
    attempts_per_episode: int = 5
    oracle_step_cap: int = 500  # follower steps per sub-task on the sampling walk
    views: ObjectNavConfig = field(default_factory=ObjectNavConfig)  # view-point rules (size is ignored)

    def __post_init__(self) -> None:
        if not 16 <= self.size <= 2048:
            raise NavmemError(f"lifelong: size must lie in 16..2048 pixels, got {self.size}")
        if not 1 <= self.min_subtasks <= self.max_subtasks <= MAX_SUBTASKS:
            raise NavmemError(f"lifelong: sub-task counts must satisfy 1 <= min <= max <= {MAX_SUBTASKS}, got "
                              f"{self.min_subtasks}..{self.max_subtasks}")
        if not self.goal_kinds or any(k not in GOAL_KINDS for k in self.goal_kinds):
            raise NavmemError(f"lifelong: goal kinds {self.goal_kinds!r} must be a non-empty subset of "
                              f"{', '.join(GOAL_KINDS)}")
        if not 0.0 <= self.revisit_share <= 1.0:
            raise NavmemError(f"lifelong: revisit_share must lie in [0, 1], got {self.revisit_share}")
        if not (math.isfinite(self.min_distance) and math.isfinite(self.max_distance)
                and 0.0 <= self.min_distance <= self.max_distance):
            raise NavmemError(f"lifelong: need 0 <= min_distance <= max_distance (finite metres), got "
                              f"{self.min_distance}, {self.max_distance}")
        if not (math.isfinite(self.success_radius) and self.success_radius > 0):
            raise NavmemError(f"lifelong: success_radius must be > 0 metres, got {self.success_radius}")
        if min(self.attempts_per_subtask, self.attempts_per_episode, self.oracle_step_cap) < 1:
            raise NavmemError("lifelong: attempt budgets and the oracle step cap must be >= 1")


@dataclass
class SubtaskPlan:
    """One sampled sub-task: its goal record, its kind and revisit flag, its image."""

    goal: Goal
    kind: str
    revisit: bool
    object_ids: tuple[int, ...]
    facts: dict = field(default_factory=dict)
    image: np.ndarray | None = None
    image_pose: AgentState | None = None
    oracle_steps: int = 0
    instances: dict = field(default_factory=dict)  # `CategoryTargets.instance_record` of its targets


@dataclass
class LifelongResult:
    """Episodes, their goal images (episode id -> sub-task index -> frame) and the per-house reports."""

    episodes: list[Episode]
    images: dict[str, dict[int, np.ndarray]]
    reports: list[SceneReport]


class _Walk:
    """The oracle's walk through an episode: where it stands and every instance it has had in view."""

    def __init__(self, sim: Simulator, start: AgentState, config: LifelongTaskConfig) -> None:
        self.sim, self.config = sim, config
        self.follower = ShortestPathFollower(sim)
        self.state = start
        self.seen: set[int] = set()
        self.path: list[Vec3] = [start.position]
        self._look(start)

    def _look(self, state: AgentState) -> None:
        self.seen |= visible_ids(self.sim, state.position, [state.heading], self.config.min_target_fraction)

    def walk_to(self, point: Vec3) -> int:
        """Follow to `point` (stopping well inside the success radius); the number of steps taken."""
        actions, states = self.follower.rollout(self.state, point, self.config.success_radius / 2.0,
                                                self.config.oracle_step_cap)
        for s in states[1:]:
            if s != self.state:
                self._look(s)
                if s.position != self.path[-1]:
                    self.path.append(s.position)
                self.state = s
        return len(actions)


def _targets_of(kind: str, obj_id: int, by_category: dict[str, CategoryTargets], category: str) -> CategoryTargets:
    """The instances that count for a goal of `kind` naming object `obj_id` of `category`."""
    cat = by_category[category]
    if kind == "category":
        return cat
    k = cat.object_ids.index(obj_id)
    return CategoryTargets(category, (obj_id,), (cat.points[k],), (cat.views[k],))


def _goal_text(sim: Simulator, kind: str, obj_id: int, rng: np.random.Generator,
               config: LifelongTaskConfig) -> tuple[str, dict, object] | str:
    """(instruction, facts, image) of a goal of `kind` on object `obj_id`; a reason string when none."""
    graph = sim.scene_graph()
    obj = graph.object(obj_id)
    if kind == "category":
        return category_instruction(obj.category), {}, None
    if kind == "description":
        described = describe_object(graph, obj)
        if described is None:
            return "description not unique"
        return described[0], described[1], None
    image = render_goal_image(sim, obj, rng, config.min_image_fraction)
    if image is None:
        return "no goal image view"
    return IMAGE_INSTRUCTION, {}, image


def _plan_subtask(sim: Simulator, walk: _Walk, kind: str, want_revisit: bool, by_category: dict[str, CategoryTargets],
                  used: set[int], rng: np.random.Generator, config: LifelongTaskConfig,
                  report: SceneReport) -> SubtaskPlan | None:
    """The next sub-task from where the walk stands (module doc); None when the attempts run out."""
    category_of = {i: c for c, t in by_category.items() for i in t.object_ids}
    seen_categories = {category_of[i] for i in walk.seen if i in category_of}

    def is_revisit(i: int) -> bool:
        if kind == "category":
            return category_of[i] in seen_categories
        return i in walk.seen

    ids = sorted(category_of)
    pools = {side: [i for i in ids if is_revisit(i) == side] for side in (True, False)}
    side = want_revisit if pools[want_revisit] else not want_revisit
    if side != want_revisit:
        _count(report, f"wanted {'revisit' if want_revisit else 'first visit'}, none left")
    pool = [i for i in pools[side] if i not in used] or pools[side]
    for _ in range(config.attempts_per_subtask):
        if not pool:
            break
        obj_id = pool[int(rng.integers(len(pool)))]
        targets = _targets_of(kind, obj_id, by_category, category_of[obj_id])
        views = targets.all_views
        dists = sim.geodesic_distances(views, walk.state.position)
        d = float(np.min(dists))
        if not (math.isfinite(d) and config.min_distance <= d <= config.max_distance):
            _count(report, "subtask: target out of distance range")
            continue
        made = _goal_text(sim, kind, obj_id, rng, config)
        if isinstance(made, str):
            _count(report, f"subtask: {made}")
            continue
        instruction, facts, image = made
        nearest = views[int(np.argmin(dists))]
        goal = Goal(position=nearest, radius=config.success_radius, instruction=instruction,
                    object_id=None if kind == "category" else obj_id, category=targets.category,
                    geodesic_distance=d, view_points=tuple(views))
        return SubtaskPlan(goal, kind, side, targets.object_ids, facts,
                           None if image is None else image.frame.copy(),  # type: ignore[attr-defined]
                           None if image is None else image.pose,  # type: ignore[attr-defined]
                           instances=targets.instance_record())
    return None


def _count(report: SceneReport, reason: str) -> None:
    report.rejected[reason] = report.rejected.get(reason, 0) + 1


def sample_episode(sim: Simulator, episode_id: str, by_category: dict[str, CategoryTargets],
                   rng: np.random.Generator, seed: int, config: LifelongTaskConfig,
                   report: SceneReport) -> tuple[Episode, dict[int, np.ndarray]] | None:
    """One lifelong episode from a random start (module doc); None when too few sub-tasks could be made."""
    start = AgentState(sim.sample_navigable(rng, island=0), float(rng.uniform(-math.pi, math.pi)))
    walk = _Walk(sim, start, config)
    count = int(rng.integers(config.min_subtasks, config.max_subtasks + 1))
    offset = int(rng.integers(len(config.goal_kinds)))
    plans: list[SubtaskPlan] = []
    used: set[int] = set()
    for j in range(count):
        kind = config.goal_kinds[(offset + j) % len(config.goal_kinds)]
        want_revisit = j > 0 and bool(rng.random() < config.revisit_share)
        plan = _plan_subtask(sim, walk, kind, want_revisit, by_category, used, rng, config, report)
        if plan is None:
            _count(report, "episode: no goal for a sub-task")
            return None
        # The revisit flag is what the walk had seen *before* this sub-task; walking it adds more.
        plan.oracle_steps = walk.walk_to(plan.goal.position)
        used.update(plan.object_ids)
        plans.append(plan)
    return _episode(episode_id, sim, start, plans, walk.path, seed, config), {
        j: p.image for j, p in enumerate(plans) if p.image is not None}


def _episode(episode_id: str, sim: Simulator, start: AgentState, plans: list[SubtaskPlan], path: list[Vec3],
             seed: int, config: LifelongTaskConfig) -> Episode:
    graph = sim.scene_graph()
    subtasks = []
    for j, p in enumerate(plans):
        record: dict = {"kind": p.kind, "revisit": p.revisit, "category": p.goal.category,
                        "facts": p.facts, "oracle_steps": p.oracle_steps, **p.instances}
        if p.image_pose is not None:
            record["image_pose"] = [*p.image_pose.position, p.image_pose.heading]
            record["image"] = f"frames/{episode_id}_{j}.png"
        subtasks.append(record)
    info = {
        "task": "lifelong",
        "split": split_of(graph.scene_id),
        "subtasks": subtasks,
        "sampler": {"name": "lifelong", "seed": int(seed), **asdict(config)},
        "house_generator_version": graph.info.get("generator_version"),
    }
    goals = tuple(p.goal for p in plans)
    return Episode(
        episode_id=episode_id, scene_id=graph.scene_id, start_position=start.position,
        start_rotation=heading_to_quaternion(start.heading), goals=goals,
        instruction="; ".join(g.instruction for g in goals), reference_path=tuple(path),
        geodesic_distance=float(sum(g.geodesic_distance or 0.0 for g in goals)), info=info,
    )


def sample_house(sim: Simulator, scene_id: str, per_house: int, seed: int,
                 config: LifelongTaskConfig = LifelongTaskConfig()) -> tuple[list[Episode], dict, SceneReport]:
    """`per_house` lifelong episodes in scene `scene_id` (loaded here; module doc)."""
    if not 1 <= per_house <= MAX_PER_HOUSE:
        raise NavmemError(f"episodes per house must lie in 1..{MAX_PER_HOUSE}, got {per_house}")
    sim.load_scene(scene_id)
    rng = np.random.default_rng([int(seed), scene_seed(scene_id), TASK_TAG])
    report = SceneReport(scene_id, split_of(scene_id), per_house)
    by_category = category_targets(sim, config.views)
    episodes: list[Episode] = []
    images: dict[str, dict[int, np.ndarray]] = {}
    if not by_category:
        _count(report, "no category with a reachable instance")
        return episodes, images, report
    while len(episodes) < per_house and report.attempts < per_house * config.attempts_per_episode:
        report.attempts += 1
        episode_id = f"{scene_id}_lifelong_{len(episodes):04d}"
        made = sample_episode(sim, episode_id, by_category, rng, seed, config, report)
        if made is None:
            continue
        episodes.append(made[0])
        images[episode_id] = made[1]
    report.found = len(episodes)
    return episodes, images, report


def sample_lifelong(scenes: Sequence[str | int], per_house: int, seed: int,
                    config: LifelongTaskConfig = LifelongTaskConfig(),
                    sim_factory: SimulatorFactory | None = None) -> LifelongResult:
    """Lifelong episodes for every scene (each sampled independently), with their goal images."""
    result = LifelongResult([], {}, [])
    for scene_id, sim in scenes_with_simulator(as_scene_ids(scenes), config.size, sim_factory):
        episodes, images, report = sample_house(sim, scene_id, per_house, seed, config)
        result.episodes.extend(episodes)
        result.images.update(images)
        result.reports.append(report)
    return result


def write_lifelong_dataset(out_dir: str | Path, result: LifelongResult) -> Path:
    """Goal images as `frames/<episode_id>_<j>.png`, then `episodes.json.gz` last (the set is complete)."""
    if not result.episodes:
        raise NavmemError(f"no valid episodes to write into {out_dir}")
    out = Path(out_dir)
    for episode_id, images in result.images.items():
        for j, frame in sorted(images.items()):
            (out / "frames").mkdir(parents=True, exist_ok=True)
            write_png(out / "frames" / f"{episode_id}_{j}.png", frame)
    path = out / "episodes.json.gz"
    save_episodes(path, result.episodes)
    return path
