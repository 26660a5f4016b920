"""GOAT-style lifelong memories (AstraNav-Memory: GOAT-1M-50L/100L/200L/500L).

One episode is a run of `min_subtasks`..`max_subtasks` sub-tasks in one house with no reset: the
agent, its occupancy map, its sightings and its frames carry over from one sub-task to the next,
so a target seen during an earlier sub-task is walked to directly (GOAT's memory reuse). Sub-task
goals cycle through GOAT's kinds (category, language description, goal image; `tasks/goals.py`),
prefer objects not yet used in the episode, and lie at least `min_distance` (geodesic) from where
the previous sub-task ended. Each sub-task is explored exactly as in the frontier pipeline
(`data/frontier.Explorer`, `explore_episode`): frontier sub-goals ranked by geodesic cost to the
target, the target once seen, the follower walking, until the target is reached or
`max_steps_per_subtask` steps. A goal image is stored as a frame (not a step) when its sub-task
begins.

**Slicing.** Every decision point t of the episode is a candidate sample for each memory length L
in `memory_lengths`. Its `memory_frames` are exactly the frames of the last L steps up to and
including step t (goal images are not steps). The label is computed for that window: a target of
the current sub-task that one of those L frames shows (the nearest such one, geodesic from the
agent at t) gives a "target" answer; otherwise the answer is the frontier chosen at t (least-cost
with probability `p_best`), even if the agent itself, remembering further back, walked to the
target. `target_action` is the action the agent took at t when it followed that same sub-goal,
-1 otherwise.

**Filter** (so short trajectories do not dominate):
1. a sample of length L needs L real steps behind it (t + 1 >= L): nothing is padded, and an
   episode shorter than L contributes no L-sample (counted as "memory L: trajectory shorter");
2. per (episode, L) at most `max_samples_per_length` samples, drawn uniformly without replacement
   from the eligible decision points (the surplus is counted as "memory L: over cap"), so a long
   episode with many decisions weighs as much per L as any other that reaches L, and short
   episodes, which only reach the small L, cannot flood the long-memory subsets.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import asdict, dataclass

import numpy as np

from navmem.data.pipelines.explorer import Explorer, SubgoalDecision
from navmem.data.pipelines.frontier import explore_episode, sample_row, start_shard, step_rows
from navmem.data.pipelines.frontier_config import FrontierConfig, check_exploration_settings
from navmem.data.store.shard import Shard
from navmem.errors import NavmemError
from navmem.scene.splits import split_of
from navmem.sim.base import Action, AgentState, SimConfig, Simulator
from navmem.tasks.goals import GOAL_KINDS, ExplorationGoal, pick_goal

MEMORY_LENGTHS: tuple[int, ...] = (50, 100, 200, 500)


@dataclass(frozen=True)
class LifelongConfig:
    """Settings of the lifelong pipeline (saved into every episode's info)."""

    seed: int = 0
    episodes_per_house: int = 1
    min_subtasks: int = 5
    max_subtasks: int = 10
    memory_lengths: tuple[int, ...] = MEMORY_LENGTHS
    max_samples_per_length: int = 8  # per (episode, memory length): the filter's cap
    decision_interval: int = 10
    p_best: float = 0.8
    max_steps_per_subtask: int = 200
    size: int = 64  # frame width (and height, unless `height` is set); the simulator must render at this size
    goal_kinds: tuple[str, ...] = GOAL_KINDS
    min_distance: float = 2.0  # from the previous sub-task's end to the nearest new target
    subgoal_radius: float = 0.5
    success_radius: float = 1.0
    min_frontier_distance: float = 0.75
    min_target_fraction: float = 0.004
    min_image_fraction: float = 0.02
    initial_spin: bool = True
    attempts_per_subtask: int = 20
    map_cell: float = 0.05
    height: int = 0  # frame height when not square; 0 = size
    current_views: int = 0  # views all around rendered at each decision (see FrontierConfig)

    def sim_config(self) -> SimConfig:
        """The simulator settings frames are rendered with (`size` wide, `height` or `size` tall)."""
        return SimConfig(width=self.size, height=self.height or self.size)

    def __post_init__(self) -> None:
        _validate(self)

    def explorer_config(self) -> FrontierConfig:
        """The frontier settings the explorer of every sub-task runs with."""
        return FrontierConfig(
            seed=self.seed, decision_interval=self.decision_interval, p_best=self.p_best,
            max_steps=self.max_steps_per_subtask, size=self.size, goal_kinds=self.goal_kinds,
            min_distance=self.min_distance, subgoal_radius=self.subgoal_radius,
            success_radius=self.success_radius, min_frontier_distance=self.min_frontier_distance,
            min_target_fraction=self.min_target_fraction, min_image_fraction=self.min_image_fraction,
            initial_spin=self.initial_spin, map_cell=self.map_cell, height=self.height,
            current_views=self.current_views,
        )


@dataclass
class Subtask:
    """One sub-task of a lifelong episode and what happened in it."""

    goal: ExplorationGoal
    image_frame: int  # frame index of its goal image, -1 without one
    first_step: int
    decisions: list[SubgoalDecision]
    outcome: str
    seen_before: bool  # a target was already in the memory when the sub-task began (GOAT's reuse case)


def _validate(config: LifelongConfig) -> None:
    if not 1 <= config.min_subtasks <= config.max_subtasks:
        raise NavmemError(f"need 1 <= min_subtasks <= max_subtasks, got {config.min_subtasks}, {config.max_subtasks}")
    if not config.memory_lengths or any(int(n) < 1 for n in config.memory_lengths):
        raise NavmemError(f"memory_lengths must be positive step counts, got {config.memory_lengths!r}")
    if config.max_samples_per_length < 1:
        raise NavmemError(f"max_samples_per_length must be >= 1, got {config.max_samples_per_length}")
    if not 0.0 <= config.p_best <= 1.0:
        raise NavmemError(f"p_best must lie in [0, 1], got {config.p_best}")
    if not config.goal_kinds or any(k not in GOAL_KINDS for k in config.goal_kinds):
        raise NavmemError(f"goal_kinds {config.goal_kinds!r} must be a non-empty subset of {GOAL_KINDS}")
    if config.episodes_per_house < 1:
        raise NavmemError(f"lifelong config: episodes_per_house must be >= 1, got {config.episodes_per_house}")
    if not math.isfinite(config.min_distance) or config.min_distance < 0:
        raise NavmemError(f"lifelong config: min_distance must be a finite distance >= 0, got {config.min_distance}")
    # A window of L steps needs L steps: with every memory length above the whole episode's step
    # budget, no sample could ever be cut.
    budget = config.max_subtasks * config.max_steps_per_subtask + (360 if config.initial_spin else 0)
    if min(int(n) for n in config.memory_lengths) > budget:
        raise NavmemError(f"lifelong config: the shortest memory length {min(config.memory_lengths)} exceeds the "
                          f"most steps an episode can have ({budget}): no sample could be made")
    check_exploration_settings(config, steps="max_steps_per_subtask", attempts="attempts_per_subtask")


def _next_goal(sim: Simulator, explorer: Explorer, kind: str, candidates: dict, rng: np.random.Generator,
               used: set[int], config: LifelongConfig, rejected: Counter) -> ExplorationGoal | None:
    """A goal of `kind` at least min_distance away from the agent, within the attempt budget."""
    for _ in range(config.attempts_per_subtask):
        goal = pick_goal(sim, kind, candidates, rng, used, config.min_image_fraction)
        if isinstance(goal, str):
            rejected[f"subtask goal: {goal}"] += 1
            continue
        d = sim.geodesic_distance(explorer.state.position, list(goal.points))
        if not (math.isfinite(d) and d >= config.min_distance):
            rejected["subtask goal: too close or unreachable"] += 1
            continue
        return goal
    return None


def run_lifelong(sim: Simulator, rng: np.random.Generator, config: LifelongConfig, candidates: dict,
                 rejected: Counter) -> tuple[Explorer, list[Subtask]]:
    """One lifelong episode: a start, then sub-tasks without reset (module doc)."""
    explorer_config = config.explorer_config()
    start = AgentState(sim.sample_navigable(rng, island=0), float(rng.uniform(-math.pi, math.pi)))
    explorer = Explorer(sim, start, explorer_config)
    if config.initial_spin:
        explorer.spin()
    count = int(rng.integers(config.min_subtasks, config.max_subtasks + 1))
    offset = int(rng.integers(len(config.goal_kinds)))
    used: set[int] = set()
    subtasks: list[Subtask] = []
    for j in range(count):
        kind = config.goal_kinds[(offset + j) % len(config.goal_kinds)]
        goal = _next_goal(sim, explorer, kind, candidates, rng, used, config, rejected)
        if goal is None:
            rejected["subtask dropped: no goal"] += 1
            continue
        used.update(goal.object_ids)
        if explorer.actions[-1] == int(Action.STOP):
            # The last sub-task ended with STOP; the simulator carries on from there (no reset).
            explorer.act(Action.STOP)
        image_frame = -1 if goal.image is None else explorer.add_image(goal.image.frame)
        first = explorer.t
        seen_before = bool(explorer.last_seen(goal.object_ids))
        decisions, outcome = explore_episode(explorer, goal, rng, explorer_config,
                                         first + config.max_steps_per_subtask, always_frontier=True)
        subtasks.append(Subtask(goal, image_frame, first, decisions, outcome, seen_before))
    return explorer, subtasks


def window_label(explorer: Explorer, goal: ExplorationGoal, decision: SubgoalDecision,
                 length: int) -> tuple[SubgoalDecision | None, str]:
    """The label of `decision` for a memory window of `length` steps, and where it came from."""
    start = decision.step - length + 1
    seen: dict[int, int] = {}
    for i in goal.object_ids:
        steps = [s for s in explorer.sightings.get(i, []) if start <= s <= decision.step]
        if steps:
            seen[i] = steps[-1]
    if seen:
        ids = sorted(seen)
        pts = [goal.point_of(i) for i in ids]
        pos = explorer.poses[decision.step].position
        d = explorer.sim.geodesic_distances(pts, pos)
        k = int(np.argmin(d))
        label = SubgoalDecision(step=decision.step, kind="target", point=pts[k], target_id=ids[k],
                                seen_step=seen[ids[k]],
                                fallback=decision if decision.kind == "frontier" else decision.fallback)
        return label, "target in window"
    frontier = decision if decision.kind == "frontier" else decision.fallback
    return frontier, "frontier"


def _same_subgoal(label: SubgoalDecision, decision: SubgoalDecision) -> bool:
    return label.kind == decision.kind and label.point == decision.point


def slice_samples(episode_id: str, explorer: Explorer, subtasks: list[Subtask], rng: np.random.Generator,
                  config: LifelongConfig, rejected: Counter) -> list[dict]:
    """Memory-length samples of one episode with the module doc's filter."""
    total = len(explorer.poses)
    rows: list[dict] = []
    for length in config.memory_lengths:
        length = int(length)
        if total < length:
            rejected[f"memory {length}: trajectory shorter"] += 1
            continue
        eligible = []
        for j, sub in enumerate(subtasks):
            for d in sub.decisions:
                if d.step + 1 < length:
                    continue
                label, source = window_label(explorer, sub.goal, d, length)
                if label is None:
                    rejected[f"memory {length}: no label"] += 1
                    continue
                eligible.append((d.step, j, d, label, source))
        if not eligible:
            rejected[f"memory {length}: no decision late enough"] += 1
            continue
        if len(eligible) > config.max_samples_per_length:
            rejected[f"memory {length}: over cap"] += len(eligible) - config.max_samples_per_length
            pick = rng.choice(len(eligible), size=config.max_samples_per_length, replace=False)
            eligible = [eligible[i] for i in sorted(int(i) for i in pick)]
        for step, j, d, label, source in eligible:
            sub = subtasks[j]
            memory = explorer.step_frames[step - length + 1: step + 1]
            action = explorer.actions[step] if _same_subgoal(label, d) else -1
            extra = {"memory_length": length, "window_start": step - length + 1, "subtask": j,
                     "label_source": source, "agent_decision": d.kind, "goal_object_ids": list(sub.goal.object_ids),
                     **explorer.views_extra(step)}
            row = sample_row(episode_id, 0, "lifelong", sub.goal, label, memory, action, sub.image_frame, extra)
            row["sample_id"] = f"{episode_id}_L{length}_s{j:02d}_t{step:05d}"
            rows.append(row)
    return rows


def generate_shard(scene_id: str, config: LifelongConfig, sim: Simulator) -> Shard:
    """Lifelong episodes and their memory-length samples for one scene; deterministic in its arguments."""
    rng, shard, candidates = start_shard(scene_id, config.seed, config.size, sim, config.height)
    settings = {"name": "lifelong", **asdict(config)}
    for k in range(config.episodes_per_house):
        explorer, subtasks = run_lifelong(sim, rng, config, candidates, shard.rejected)
        if not subtasks:
            shard.rejected["episode without subtasks"] += 1
            continue
        episode_id = f"{scene_id}_lifelong_{k:04d}"
        samples = slice_samples(episode_id, explorer, subtasks, rng, config, shard.rejected)
        if not samples:
            shard.rejected["episode without samples"] += 1
            continue
        shard.samples.extend(samples)
        shard.steps.extend(step_rows(episode_id, explorer))
        shard.frames[episode_id] = np.stack(explorer.frames)
        info = {
            "subtasks": [{**s.goal.to_info(), "first_step": s.first_step, "goal_image_frame": s.image_frame,
                          "decisions": len(s.decisions), "outcome": s.outcome, "seen_before": s.seen_before}
                         for s in subtasks],
            "start": [*explorer.poses[0].position, explorer.poses[0].heading],
            "samples_per_length": dict(Counter(str(json.loads(r["extra_json"])["memory_length"]) for r in samples)),
            "config": settings,
        }
        shard.episodes.append({
            "episode_id": episode_id, "scene_id": scene_id,
            "split": split_of(scene_id), "pipeline": "lifelong",
            "instruction": "; ".join(s.goal.instruction for s in subtasks),
            "num_steps": len(explorer.poses), "info_json": json.dumps(info, sort_keys=True),
        })
    return shard
