"""OVON-style frontier-subgoal data (AstraNav-Memory, "Task-Aligned End-to-End Training"; MTU3D's recipe).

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
   (AstraNav-Memory: success is stopping within 1 m) with a STOP. A frontier the follower will not walk to
   (it stops at once) yields no sample and is not offered again; three such refusals in a row end
   the episode ("stuck").

A sample is one decision: the instruction, the (pose, frame) history so far (`memory_frames`: every
step's frame up to and including the decision step), and the answer `format_answer(kind, x, y)` in
the navigator's map frame (`models/prompt.py`: x = world x, y = world z). `extra_json` records the
decision step, whether the chosen frontier was the least-cost one, the frontiers and all their costs.
An image goal's picture is frame 0 of its episode (`goal_image_frame`); the steps' frames follow.

The exploring agent is `navmem.data.pipelines.explorer.Explorer`, shared with the lifelong pipeline
(`navmem.data.pipelines.lifelong`), which keeps one across sub-tasks; the settings are
`navmem.data.pipelines.frontier_config.FrontierConfig`.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import asdict

import numpy as np

from navmem.data.pipelines.explorer import Explorer, SubgoalDecision, Vec3
from navmem.data.pipelines.frontier_config import FrontierConfig
from navmem.data.store.shard import Shard
from navmem.errors import NavmemError
from navmem.policies.coordinates import format_answer, world_to_map
from navmem.scene.house import scene_seed
from navmem.scene.splits import split_of
from navmem.sim.base import Action, AgentState, Simulator
from navmem.tasks.goals import ExplorationGoal, goal_candidates, pick_goal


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
