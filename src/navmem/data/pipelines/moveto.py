"""The VLMB Stage-1 move-to sampler (Move-to-Anything, Sec. 3.2 and Appendix A.1), rule by rule.

For one segment, from a start pose:

1. Visible ids: the instance ids of the start view's semantic observation (-1, "nothing hit", dropped).
2. Candidates: visible objects whose category is not in `EXCLUDED_CATEGORIES` and not empty, whose
   footprint centre (the OBB centre on the floor plane) snaps onto the navigable map (`snap_goal`:
   within 1.5 m and inside the object's own room), with a finite geodesic distance d from the start to
   that snapped point (one distance field from the start).
3. Uniqueness: keep objects whose category occurs exactly once among the visible non-excluded objects.
   A.1 counts within the reachable candidates; counting over everything in view is stricter and
   guarantees that "move to the <category>" names exactly one thing in the frame.
4. Distance: keep 3.0 m <= d <= 10.0 m.
5. Visibility (our addition, the "visually distinguishable" of Sec. 3.2): the target covers at least
   `min_target_fraction` of the frame, so its first frame really shows it.
6. Choice: uniform over what is left, preferring objects not yet used as a goal in this house
   (Sec. 3.3: "minimising the repetition of goals"); the goal is the snapped point p*.
7. Validation: the shortest-path follower (radius 3 m, cap 150 steps) from the start pose must come
   within the radius: success iff some step t in 1..150 has dist_g(p_t, p*) <= 3 m (the follower
   stops as soon as it is inside, so the last state decides).
8. Record: "move to the <category>", the reference path (the positions the follower visits, repeats
   from turning dropped), the geodesic distance, and metadata.

A chain of N segments runs without reset: segment k+1 starts at the pose where the follower stopped,
and its view picks the next goal. Instructions are joined by "; ", reference paths concatenated (the
shared junction point once), geodesic distances summed, the first RGB frame of every segment kept
(`frames/<episode_id>_<k>.png`). The episode is valid only if every segment succeeds.

Start poses are balanced over room kinds (round-robin over the kinds present in the largest navigable
island, a kind skipped after `patience` failed attempts) and drawn from
`numpy.random.default_rng([seed, scene_seed(scene_id)])`, so each scene's episodes depend only on the
arguments. Everything here goes through the `Simulator` protocol (`sim/base.py`), so any backend
that implements it can be sampled.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from navmem.episode import MOVE_TO_RADIUS, Episode, Goal, save_episodes
from navmem.errors import NavmemError
from navmem.files import write_png
from navmem.scene.house import scene_seed
from navmem.scene.splits import as_scene_ids, split_of
from navmem.sim.base import (
    Action,
    AgentState,
    SceneGraph,
    Simulator,
    SimulatorFactory,
    heading_to_quaternion,
)
from navmem.sim.follower import ShortestPathFollower
from navmem.tasks.goals import EXCLUDED_CATEGORIES, snap_goal
from navmem.tasks.sampling import MoveToResult, SceneReport, scenes_with_simulator

Vec3 = tuple[float, float, float]

MIN_GOAL_DISTANCE = 3.0
MAX_GOAL_DISTANCE = 10.0
FOLLOWER_STEP_CAP = 150
MAX_PER_HOUSE = 10_000  # episodes asked of one scene: more is a typo (the attempt budget grows with it)
MAX_SEGMENTS = 100


@dataclass(frozen=True)
class MoveToConfig:
    """Sampler settings (saved into every episode's info)."""

    size: int = 128  # frame width and height
    radius: float = MOVE_TO_RADIUS
    min_distance: float = MIN_GOAL_DISTANCE
    max_distance: float = MAX_GOAL_DISTANCE
    step_cap: int = FOLLOWER_STEP_CAP
    min_target_fraction: float = 0.001  # of the frame's pixels
    attempts_per_episode: int = 40  # the house's budget is per_house times this
    patience: int = 12  # failed attempts on one room kind before the round-robin moves on

    def __post_init__(self) -> None:
        # The goal band must be finite, ordered, and start at or past the success radius (a start
        # inside the radius would be an episode solved by stopping at once).
        low, high = self.min_distance, self.max_distance
        if not (math.isfinite(low) and math.isfinite(high)):
            raise NavmemError(f"goal distance band {low}..{high}: both ends must be finite")
        if low < self.radius:
            raise NavmemError(f"minimum goal distance {low:g} m is inside the {self.radius:g} m success radius: "
                              "episodes would start already at the goal")
        if high <= low:
            raise NavmemError(f"maximum goal distance {high:g} m must exceed the minimum {low:g} m")
        # Settings under which no segment can ever pass: refuse them before any work starts.
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise NavmemError(f"move-to config: radius must be a positive number of metres, got {self.radius}")
        if self.step_cap < 1:
            raise NavmemError(f"move-to config: step_cap must be >= 1 (the follower needs a step), got {self.step_cap}")
        if self.attempts_per_episode < 1:
            raise NavmemError(f"move-to config: attempts_per_episode must be >= 1, got {self.attempts_per_episode}")
        if self.patience < 1:
            raise NavmemError(f"move-to config: patience must be >= 1, got {self.patience}")
        if not (math.isfinite(self.min_target_fraction) and 0.0 <= self.min_target_fraction < 1.0):
            raise NavmemError(f"move-to config: min_target_fraction must lie in [0, 1), got {self.min_target_fraction}")
        if not 8 <= self.size <= 4096:
            raise NavmemError(f"move-to config: size must lie in 8..4096 pixels, got {self.size}")


@dataclass
class Segment:
    """One validated move-to segment."""

    goal: Goal
    path: list[Vec3]
    end: AgentState
    frame: np.ndarray
    visible_ids: list[int]
    room_id: int
    room_kind: str


def _room_kind(graph: SceneGraph, room_id: int) -> str:
    room = graph.room(room_id)
    return "shared" if room is None else room.kind


def sample_segment(
    sim: Simulator, state: AgentState, rng: np.random.Generator, config: MoveToConfig, used: set[int]
) -> Segment | str:
    """One move-to segment from `state` (module doc, rules 1-8); a rejection reason string on failure."""
    graph = sim.scene_graph()
    obs = sim.set_state(state)
    sem = obs.semantic
    ids, counts = np.unique(sem[sem >= 0], return_counts=True)
    pixels = {int(i): int(c) for i, c in zip(ids, counts)}
    objects = {o.instance_id: o for o in graph.objects}
    visible = [objects[i] for i in sorted(pixels) if i in objects]
    informative = [o for o in visible if o.category and o.category not in EXCLUDED_CATEGORIES]
    if not informative:
        return "nothing visible"
    per_category = Counter(o.category for o in informative)
    unique = [o for o in informative if per_category[o.category] == 1]
    if not unique:
        return "no unique category"
    snapped = {o.instance_id: snap_goal(sim, o) for o in unique}
    reachable = [o for o in unique if snapped[o.instance_id] is not None]
    if not reachable:
        return "snap failed"
    # One distance field from the start serves every candidate (distances are symmetric).
    pts = np.array([snapped[o.instance_id] for o in reachable])
    dists = sim.geodesic_distances(pts, state.position)
    min_px = max(1, int(math.ceil(config.min_target_fraction * sem.size)))
    in_range = [
        (o, float(d)) for o, d in zip(reachable, dists)
        if math.isfinite(d) and config.min_distance <= d <= config.max_distance and pixels[o.instance_id] >= min_px
    ]
    if not in_range:
        return "no candidate in range"
    fresh = [c for c in in_range if c[0].instance_id not in used]
    pool = fresh or in_range
    obj, dist = pool[int(rng.integers(len(pool)))]
    goal_point = snapped[obj.instance_id]
    actions, states = ShortestPathFollower(sim).rollout(state, goal_point, config.radius, config.step_cap)
    end = states[-1]
    final = sim.geodesic_distance(end.position, goal_point)
    if not (actions and actions[-1] == Action.STOP and final <= config.radius):
        return "follower failed"
    path: list[Vec3] = []
    for s in states:
        p = tuple(float(v) for v in s.position)
        if not path or p != path[-1]:
            path.append(p)  # type: ignore[arg-type]
    instruction = f"move to the {obj.category}"
    goal = Goal(
        position=tuple(float(v) for v in goal_point),  # type: ignore[arg-type]
        radius=config.radius,
        instruction=instruction,
        object_id=obj.instance_id,
        category=obj.category,
        geodesic_distance=dist,
    )
    return Segment(goal, path, end, obs.rgb.copy(), sorted(pixels), obj.room_id, _room_kind(graph, obj.room_id))


class _StartSampler:
    """Start poses in the largest navigable island (island 0), round-robin over room kinds."""

    def __init__(self, sim: Simulator, rng: np.random.Generator) -> None:
        graph = sim.scene_graph()
        self.sim, self.rng = sim, rng
        if not sim.islands():
            raise NavmemError(f"scene {graph.scene_id}: no navigable floor")
        self.rooms: dict[str, list] = {}
        for room in graph.rooms:
            if len(sim.navigable_points(within=room.bounds, island=0)):
                self.rooms.setdefault(room.kind, []).append(room)
        self.kinds = sorted(self.rooms)
        if not self.kinds:
            raise NavmemError(f"scene {graph.scene_id}: no room overlaps the largest navigable island")

    def sample(self, kind: str) -> AgentState:
        """A uniform navigable point of a random room of `kind`, with a uniform heading."""
        rooms = self.rooms[kind]
        room = rooms[int(self.rng.integers(len(rooms)))]
        p = self.sim.sample_navigable(self.rng, island=0, within=room.bounds)
        heading = float(self.rng.uniform(-math.pi, math.pi))
        return AgentState(p, heading)


def sample_house(
    sim: Simulator, scene_id: str, per_house: int, segments: int, seed: int, config: MoveToConfig
) -> tuple[list[Episode], dict[str, list[np.ndarray]], SceneReport]:
    """`per_house` chained episodes of `segments` segments in scene `scene_id` (loaded here; module doc)."""
    _check_counts(per_house, segments)
    sim.load_scene(scene_id)
    rng = np.random.default_rng([int(seed), scene_seed(scene_id)])
    graph = sim.scene_graph()
    report = SceneReport(scene_id, split_of(scene_id), per_house)
    starts = _StartSampler(sim, rng)
    used: set[int] = set()
    episodes: list[Episode] = []
    frames: dict[str, list[np.ndarray]] = {}
    kind_index, fails_here = 0, 0
    budget = per_house * config.attempts_per_episode
    while len(episodes) < per_house and report.attempts < budget:
        report.attempts += 1
        kind = starts.kinds[kind_index % len(starts.kinds)]
        start = starts.sample(kind)
        chain: list[Segment] = []
        state = start
        reason = ""
        for _ in range(segments):
            seg = sample_segment(sim, state, rng, config, used)
            if isinstance(seg, str):
                reason = seg
                break
            chain.append(seg)
            state = seg.end
        if len(chain) < segments:
            key = reason if not chain else f"segment {len(chain) + 1}: {reason}"
            report.rejected[key] = report.rejected.get(key, 0) + 1
            fails_here += 1
            if fails_here >= config.patience:
                kind_index, fails_here = kind_index + 1, 0
            continue
        episode_id = f"{graph.scene_id}_s{segments}_{len(episodes):04d}"
        episodes.append(_episode(episode_id, graph, kind, start, chain, seed, segments, config))
        frames[episode_id] = [s.frame for s in chain]
        used.update(s.goal.object_id for s in chain if s.goal.object_id is not None)
        kind_index, fails_here = kind_index + 1, 0
    report.found = len(episodes)
    return episodes, frames, report


def _check_counts(per_house: int, segments: int) -> None:
    """Episode and segment counts are bounded before anything is allocated for them."""
    if not 1 <= per_house <= MAX_PER_HOUSE:
        raise NavmemError(f"episodes per house must lie in 1..{MAX_PER_HOUSE}, got {per_house}")
    if not 1 <= segments <= MAX_SEGMENTS:
        raise NavmemError(f"segments per episode must lie in 1..{MAX_SEGMENTS}, got {segments}")


def _episode(
    episode_id: str, graph: SceneGraph, start_kind: str, start: AgentState,
    chain: list[Segment], seed: int, segments: int, config: MoveToConfig,
) -> Episode:
    path: list[Vec3] = []
    for seg in chain:
        path.extend(seg.path if not path else seg.path[1:])  # the junction point once
    info = {
        "split": split_of(graph.scene_id),
        "segments": segments,
        "start_room": start_kind,
        "object_ids": [int(s.goal.object_id) for s in chain],  # type: ignore[arg-type]
        "categories": [s.goal.category for s in chain],
        "room_ids": [s.room_id for s in chain],
        "rooms": [s.room_kind for s in chain],
        "visible_ids": [s.visible_ids for s in chain],
        "segment_path_lengths": [len(s.path) for s in chain],
        "frames": [f"frames/{episode_id}_{k}.png" for k in range(len(chain))],
        "sampler": {"name": "moveto", "seed": int(seed), **asdict(config)},
        # Scene ids name a seed, not a house: the generator version says which house the seed built.
        "house_generator_version": graph.info.get("generator_version"),
    }
    return Episode(
        episode_id=episode_id,
        scene_id=graph.scene_id,
        start_position=tuple(float(v) for v in start.position),  # type: ignore[arg-type]
        start_rotation=heading_to_quaternion(start.heading),
        goals=tuple(s.goal for s in chain),
        instruction="; ".join(s.goal.instruction for s in chain),
        reference_path=tuple(path),
        geodesic_distance=float(sum(s.goal.geodesic_distance or 0.0 for s in chain)),
        info=info,
    )


def sample_moveto(
    scenes: Sequence[str | int],
    per_house: int,
    segments: int,
    seed: int,
    config: MoveToConfig = MoveToConfig(),
    frames_dir: str | Path | None = None,
    sim_factory: SimulatorFactory | None = None,
) -> MoveToResult:
    """Episodes for every scene in `scenes` (each sampled independently, see the module doc).

    `sim_factory` builds the simulator (default: the embedded one at `config.size`). With
    `frames_dir`, each scene's frames are written there as soon as it is done (PNG, atomically)
    instead of being kept in `result.frames`, so memory stays flat on long runs.
    """
    _check_counts(per_house, segments)
    result = MoveToResult([], {}, [])
    for scene_id, sim in scenes_with_simulator(as_scene_ids(scenes), config.size, sim_factory):
        episodes, frames, report = sample_house(sim, scene_id, per_house, segments, seed, config)
        result.episodes.extend(episodes)
        result.reports.append(report)
        if frames_dir is None:
            result.frames.update(frames)
        else:
            write_frames(frames_dir, frames)
    return result


def write_frames(frames_dir: str | Path, frames: dict[str, list[np.ndarray]]) -> None:
    """Write `<episode_id>_<k>.png` for every segment frame (atomically; the folder is made on demand)."""
    if not frames:
        return
    out = Path(frames_dir)
    out.mkdir(parents=True, exist_ok=True)
    for episode_id, images in frames.items():
        for k, rgb in enumerate(images):
            write_png(out / f"{episode_id}_{k}.png", rgb)


def sample_moveto_episodes(
    scenes: Sequence[str | int], per_house: int, segments: int, seed: int, size: int = 128
) -> list[Episode]:
    """Just the episodes of `sample_moveto` (no frames written)."""
    return sample_moveto(scenes, per_house, segments, seed, MoveToConfig(size=size)).episodes


def write_moveto_dataset(out_dir: str | Path, result: MoveToResult) -> Path:
    """Write any frames still held, then `episodes.json.gz` last (its presence means the set is complete)."""
    if not result.episodes:
        raise NavmemError(f"no valid episodes to write into {out_dir}")
    out = Path(out_dir)
    write_frames(out / "frames", result.frames)
    path = out / "episodes.json.gz"
    save_episodes(path, result.episodes)
    return path
