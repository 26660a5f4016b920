"""The embedded object-goal benchmark (HM3D-OVON's shape, AstraNav-Memory's evaluation task).

An episode asks for a category by name, in an open vocabulary: the instruction is "find a <name>"
with the category's own name or, with probability `synonym_share`, one of its synonyms
(`scene.categories.SYNONYMS`). Every reachable instance of the category is a target:

1. **Instances.** The objects of the category that the move-to sampler accepts as goals (their
   footprint centre snaps onto the largest island inside their own room, `tasks.goals.goal_candidates`).
2. **View points** (`view_points`): navigable points of the largest island within `view_radius`
   (1 m) of the instance's footprint (its oriented rectangle on the floor), inside the instance's
   own room (so a point behind a wall never counts), thinned to one per `view_spacing` lattice
   cell and at most `max_view_points` per instance. An instance without any is not a target.
3. **Start.** A navigable point of the largest island whose geodesic distance to the nearest view
   point lies in [`min_distance`, `max_distance`] (5-30 m), drawn uniformly from all such points,
   with a uniform heading; no target may be in view from it at any heading of a full turn in place
   (`min_target_fraction` of a frame's pixels counts as in view), so the agent must search.
4. **Success**: stopping within `success_radius` (1 m) of any instance's view points. The episode
   holds one `Goal` whose `view_points` are all the targets' points; its `position` is the
   view point nearest the start (geodesic), where the oracle walks, as habitat's oracle agents do.

Categories are drawn per house preferring ones not asked yet. Sampling is deterministic in
(seed, scene): each house has its own Generator, as in the move-to sampler.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from navmem.episode import Episode, Goal
from navmem.errors import NavmemError
from navmem.scene.categories import SYNONYMS
from navmem.scene.house import SceneObject, scene_seed
from navmem.scene.splits import as_scene_ids, split_of
from navmem.sim.base import (
    AgentState,
    Simulator,
    SimulatorFactory,
    heading_to_quaternion,
)
from navmem.sim.scenes import scene_name
from navmem.tasks.goals import article, goal_candidates
from navmem.tasks.sampling import MoveToResult, SceneReport, scenes_with_simulator

Vec3 = tuple[float, float, float]

MAX_PER_HOUSE = 1000
TASK_TAG = 2  # mixed into each house's seed: objectnav draws differ from move-to's with the same seed


@dataclass(frozen=True)
class ObjectNavConfig:
    """Settings of the object-goal sampler (saved into every episode's info)."""

    size: int = 128  # frame width and height the visibility check renders at
    min_distance: float = 5.0  # start to the nearest view point, geodesic metres
    max_distance: float = 30.0
    success_radius: float = 1.0
    view_radius: float = 1.0  # view points lie this close to the object's footprint
    view_spacing: float = 0.25  # one view point per lattice cell of this side
    max_view_points: int = 32  # per instance
    synonym_share: float = 0.3  # share of instructions that use a synonym
    min_target_fraction: float = 0.004  # of a frame's pixels, for a target to count as in view
    attempts_per_episode: int = 30  # starts tried per episode

    def __post_init__(self) -> None:
        if not 16 <= self.size <= 2048:
            raise NavmemError(f"objectnav: size must lie in 16..2048 pixels, got {self.size}")
        if not (math.isfinite(self.min_distance) and math.isfinite(self.max_distance)
                and 0.0 <= self.min_distance <= self.max_distance):
            raise NavmemError(f"objectnav: need 0 <= min_distance <= max_distance (finite metres), got "
                              f"{self.min_distance}, {self.max_distance}")
        for name in ("success_radius", "view_radius", "view_spacing"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= 100.0):
                raise NavmemError(f"objectnav: {name} must lie in (0, 100] metres, got {value}")
        if not 0.0 <= self.synonym_share <= 1.0:
            raise NavmemError(f"objectnav: synonym_share must lie in [0, 1], got {self.synonym_share}")
        if self.max_view_points < 1 or self.attempts_per_episode < 1:
            raise NavmemError("objectnav: max_view_points and attempts_per_episode must be >= 1")


def footprint_distance(obj: SceneObject, xs: np.ndarray, zs: np.ndarray) -> np.ndarray:
    """Floor distance from points (x, z) to the object's oriented footprint rectangle (0 inside)."""
    dx, dz = xs - obj.position[0], zs - obj.position[2]
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    # world -> object frame: the inverse of `categories.rotate_local`
    lx, lz = c * dx - s * dz, s * dx + c * dz
    ex = np.maximum(np.abs(lx) - obj.size[0] / 2.0, 0.0)
    ez = np.maximum(np.abs(lz) - obj.size[2] / 2.0, 0.0)
    return np.hypot(ex, ez)


def view_points(sim: Simulator, obj: SceneObject, config: ObjectNavConfig = ObjectNavConfig()) -> list[Vec3]:
    """The instance's view points (module doc, rule 2), in a fixed order."""
    reach = config.view_radius + max(obj.size[0], obj.size[2])
    x, z = obj.position[0], obj.position[2]
    pts = sim.navigable_points(within=(x - reach, z - reach, x + reach, z + reach), island=0)
    if not len(pts):
        return []
    keep = footprint_distance(obj, pts[:, 0], pts[:, 2]) <= config.view_radius
    room = sim.scene_graph().room(obj.room_id)
    if room is not None:
        x0, z0, x1, z1 = room.bounds
        keep &= (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 2] >= z0) & (pts[:, 2] <= z1)
    pts = pts[keep]
    if not len(pts):
        return []
    # One point per lattice cell: the one nearest the cell's centre (deterministic, order-free).
    cells = np.floor(pts[:, [0, 2]] / config.view_spacing).astype(np.int64)
    centre = (cells + 0.5) * config.view_spacing
    off = np.hypot(pts[:, 0] - centre[:, 0], pts[:, 2] - centre[:, 1])
    order = np.lexsort((off, cells[:, 1], cells[:, 0]))
    _, first = np.unique(cells[order], axis=0, return_index=True)
    chosen = pts[order[first]]
    if len(chosen) > config.max_view_points:  # evenly spread over the sorted list
        chosen = chosen[np.linspace(0, len(chosen) - 1, config.max_view_points).round().astype(int)]
    return [(float(p[0]), float(p[1]), float(p[2])) for p in chosen]


@dataclass(frozen=True)
class CategoryTargets:
    """The targets of one category in the loaded scene: instances, their snapped points, view points."""

    category: str
    object_ids: tuple[int, ...]
    points: tuple[Vec3, ...]  # snapped point of each instance
    views: tuple[tuple[Vec3, ...], ...]  # view points of each instance

    @property
    def all_views(self) -> list[Vec3]:
        """Every instance's view points, in instance order."""
        return [p for v in self.views for p in v]

    def instance_record(self) -> dict:
        """Which instances a goal's `view_points` belong to, as episodes record it (`interop/instances.py`
        splits the goal back into them): ids, view points per instance, snapped points."""
        return {"object_ids": list(self.object_ids), "view_points_per_object": [len(v) for v in self.views],
                "object_positions": [list(p) for p in self.points]}


def category_targets(sim: Simulator, config: ObjectNavConfig = ObjectNavConfig()) -> dict[str, CategoryTargets]:
    """Category -> its targets (module doc, rules 1-2), for the categories with at least one target."""
    graph = sim.scene_graph()
    by_category: dict[str, list[tuple[int, Vec3, tuple[Vec3, ...]]]] = {}
    for instance_id, point in sorted(goal_candidates(sim).items()):
        obj = graph.object(instance_id)
        views = tuple(view_points(sim, obj, config))
        if views:
            by_category.setdefault(obj.category, []).append((instance_id, point, views))
    return {c: CategoryTargets(c, tuple(i for i, _, _ in rows), tuple(p for _, p, _ in rows),
                               tuple(v for _, _, v in rows))
            for c, rows in sorted(by_category.items())}


def visible_ids(sim: Simulator, position: Vec3, headings: Sequence[float], min_fraction: float) -> set[int]:
    """Instance ids covering at least `min_fraction` of the frame from `position` at any of `headings`."""
    seen: set[int] = set()
    for h in headings:
        sem = sim.set_state(AgentState(position, float(h))).semantic
        min_px = max(1, int(math.ceil(min_fraction * sem.size)))
        ids, counts = np.unique(sem[sem >= 0], return_counts=True)
        seen.update(int(i) for i, c in zip(ids, counts) if c >= min_px)
    return seen


def spin_headings(sim: Simulator, heading: float) -> list[float]:
    """The headings of a full turn in place from `heading`, one per turn step."""
    turns = int(round(360.0 / sim.config.turn_deg))
    return [heading + k * math.radians(sim.config.turn_deg) for k in range(turns)]


def instruction_for(category: str, rng: np.random.Generator, synonym_share: float) -> tuple[str, str]:
    """("find a <name>", name): the category's name or, with probability `synonym_share`, a synonym."""
    name = category
    others = SYNONYMS.get(category, ())
    if others and rng.random() < synonym_share:
        name = others[int(rng.integers(len(others)))]
    return f"find {article(name)} {name}", name


def sample_start(sim: Simulator, targets: CategoryTargets, rng: np.random.Generator, config: ObjectNavConfig,
                 distance_range: tuple[float, float]) -> tuple[AgentState, float] | str:
    """A start in distance range of the nearest view point with no target in view (rule 3); a reason on failure."""
    pts = sim.navigable_points(island=0)
    d = sim.geodesic_distances(pts, targets.all_views)
    lo, hi = distance_range
    idx = np.flatnonzero(np.isfinite(d) & (d >= lo) & (d <= hi))
    if idx.size == 0:
        return "no start in distance range"
    i = int(idx[int(rng.integers(idx.size))])
    p = (float(pts[i, 0]), float(pts[i, 1]), float(pts[i, 2]))
    heading = float(rng.uniform(-math.pi, math.pi))
    if visible_ids(sim, p, spin_headings(sim, heading), config.min_target_fraction) & set(targets.object_ids):
        return "target visible at start"
    return AgentState(p, heading), float(d[i])


def nearest_instance(sim: Simulator, targets: CategoryTargets, position: Vec3) -> int:
    """Index of the instance whose view points are nearest to `position` (geodesic)."""
    d = [sim.geodesic_distance(position, list(v)) for v in targets.views]
    return int(np.argmin(d))


def objectnav_episode(episode_id: str, sim: Simulator, targets: CategoryTargets, start: AgentState,
                      distance: float, instruction: str, name: str, seed: int, config: ObjectNavConfig) -> Episode:
    """The episode record of one sampled (category, start) (rule 4)."""
    graph = sim.scene_graph()
    views = targets.all_views
    nearest_view = views[int(np.argmin(sim.geodesic_distances(views, start.position)))]
    goal = Goal(position=nearest_view, radius=config.success_radius, instruction=instruction,
                category=targets.category, geodesic_distance=distance, view_points=tuple(views))
    info = {
        "task": "objectnav",
        "split": split_of(graph.scene_id),
        "category": targets.category,
        "instruction_name": name,
        **targets.instance_record(),
        "nearest_object_id": targets.object_ids[nearest_instance(sim, targets, start.position)],
        "sampler": {"name": "objectnav", "seed": int(seed), **asdict(config)},
        "house_generator_version": graph.info.get("generator_version"),
    }
    return Episode(
        episode_id=episode_id, scene_id=graph.scene_id,
        start_position=start.position, start_rotation=heading_to_quaternion(start.heading),
        goals=(goal,), instruction=instruction,
        reference_path=tuple(tuple(float(v) for v in p) for p in sim.shortest_path(start.position, nearest_view)),
        geodesic_distance=distance, info=info,
    )


def sample_house(sim: Simulator, scene_id: str, per_house: int, seed: int,
                 config: ObjectNavConfig = ObjectNavConfig()) -> tuple[list[Episode], SceneReport]:
    """`per_house` object-goal episodes in scene `scene_id` (loaded here; module doc)."""
    if not 1 <= per_house <= MAX_PER_HOUSE:
        raise NavmemError(f"episodes per house must lie in 1..{MAX_PER_HOUSE}, got {per_house}")
    sim.load_scene(scene_id)
    rng = np.random.default_rng([int(seed), scene_seed(scene_id), TASK_TAG])
    report = SceneReport(scene_id, split_of(scene_id), per_house)
    by_category = category_targets(sim, config)
    episodes: list[Episode] = []
    asked: set[str] = set()
    if not by_category:
        report.rejected["no category with a reachable instance"] = 1
        return episodes, report
    names = sorted(by_category)
    while len(episodes) < per_house and report.attempts < per_house * config.attempts_per_episode:
        report.attempts += 1
        fresh = [c for c in names if c not in asked] or names
        category = fresh[int(rng.integers(len(fresh)))]
        found = sample_start(sim, by_category[category], rng, config, (config.min_distance, config.max_distance))
        if isinstance(found, str):
            report.rejected[found] = report.rejected.get(found, 0) + 1
            asked.add(category)  # try another category next; it comes back once every one was asked
            continue
        start, distance = found
        instruction, name = instruction_for(category, rng, config.synonym_share)
        episode_id = f"{scene_name(scene_id)}_objectnav_{len(episodes):04d}"
        episodes.append(objectnav_episode(episode_id, sim, by_category[category], start, distance,
                                          instruction, name, seed, config))
        asked.add(category)
    report.found = len(episodes)
    return episodes, report


def sample_objectnav(scenes: Sequence[str | int], per_house: int, seed: int,
                     config: ObjectNavConfig = ObjectNavConfig(),
                     sim_factory: SimulatorFactory | None = None) -> MoveToResult:
    """Object-goal episodes for every scene (each sampled independently); no frames."""
    result = MoveToResult([], {}, [])
    for scene_id, sim in scenes_with_simulator(as_scene_ids(scenes), config.size, sim_factory):
        episodes, report = sample_house(sim, scene_id, per_house, seed, config)
        result.episodes.extend(episodes)
        result.reports.append(report)
    return result
