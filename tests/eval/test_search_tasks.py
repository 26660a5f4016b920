"""The harness on the object-goal and lifelong benchmarks: nearest-target scoring, goal images, the
first-visit / revisit split, and the frontier baselines' memory settings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navmem.agents.base import GoalSpec
from navmem.agents.frontier import FrontierAgent, FrontierAgentConfig
from navmem.episode import Goal
from navmem.eval.rollout import run_episode
from navmem.sim.base import Action, AgentState, SimConfig
from navmem.sim.embedded import EmbeddedSimulator
from navmem.sim.goal_geometry import goal_distance
from navmem.tasks.goals import goal_candidates, render_goal_image
from navmem.tasks.lifelong import LifelongTaskConfig, sample_lifelong
from navmem.tasks.metrics import EpisodeResult, SubgoalResult, aggregate, subtask_summary


@pytest.fixture(scope="module")
def sim():
    s = EmbeddedSimulator(config=SimConfig(width=64, height=64))
    yield s
    s.close()


@pytest.fixture(scope="module")
def lifelong_episode():
    config = LifelongTaskConfig(size=64, min_subtasks=3, max_subtasks=3, goal_kinds=("image",))
    return sample_lifelong([9], 1, seed=0, config=config).episodes[0]


def test_goal_distance_is_to_the_nearest_target(sim) -> None:
    sim.load_scene("house_00004")
    rng = np.random.default_rng(0)
    pts = [sim.sample_navigable(rng, island=0) for _ in range(6)]
    here = pts[0]
    goal = Goal(position=pts[1], radius=1.0, view_points=tuple(pts[1:]))
    assert goal_distance(sim, here, goal) == pytest.approx(min(sim.geodesic_distance(here, p) for p in pts[1:]), abs=0.01)
    assert goal_distance(sim, here, Goal(position=pts[1])) == pytest.approx(sim.geodesic_distance(here, pts[1]))


class _Recorder:
    """Walks a little, then stops; keeps what each step was shown."""

    def __init__(self) -> None:
        self.shown: list[tuple[int, np.ndarray | None, tuple]] = []

    def reset(self, goal: GoalSpec) -> None:
        self.kind = goal.kind

    def act(self, obs) -> Action:
        self.shown.append((obs.subgoal, obs.info.get("goal_image"), obs.state.position))
        steps_here = sum(1 for s, _, _ in self.shown if s == obs.subgoal)
        return Action.STOP if steps_here > 3 else Action.TURN_LEFT


def test_image_goals_reach_the_agent_and_the_split_is_recorded(sim, lifelong_episode) -> None:
    e = lifelong_episode
    agent = _Recorder()
    result = run_episode(sim, agent, e, max_steps=100)
    assert agent.kind == "lifelong"
    for j, sub in enumerate(e.info["subtasks"]):
        x, y, z, h = sub["image_pose"]
        expected = sim.set_state(AgentState((x, y, z), h)).rgb
        images = [img for s, img, _ in agent.shown if s == j]
        assert images and all(np.array_equal(img, expected) for img in images)
    # rendering the goal image did not move the agent: it only turned in place
    assert {p for _, _, p in agent.shown} == {tuple(e.start_position)}
    assert [s.revisit for s in result.subgoals] == [sub["revisit"] for sub in e.info["subtasks"]]
    again = EpisodeResult.from_record(result.to_record())
    assert again == result and all(s.start_distance is not None for s in again.subgoals)


def _sub(index: int, success: bool, revisit: bool, start: float, walked: float) -> SubgoalResult:
    d = 0.5 if success else 4.0
    return SubgoalResult(index, 1.0, (0.0, 0.0, 0.0), d, d, True, walked, 10, start_distance=start, revisit=revisit)


def test_subtask_summary_splits_first_visits_and_revisits() -> None:
    a = EpisodeResult("a", "s", (_sub(0, True, False, 4.0, 8.0), _sub(1, True, True, 3.0, 3.0)), ((0.0, 0.0, 0.0),),
                      (0.0,), 0, 20, 7.0)
    b = EpisodeResult("b", "s", (_sub(0, False, False, 5.0, 9.0), _sub(1, True, True, 2.0, 4.0)), ((0.0, 0.0, 0.0),),
                      (0.0,), 0, 20, 7.0)
    summary = subtask_summary([b, a])
    assert summary["all"]["count"] == 4
    assert summary["first_visit"]["success"]["mean"] == 0.5
    assert summary["first_visit"]["spl"]["mean"] == pytest.approx((4.0 / 8.0 + 0.0) / 2)
    assert summary["revisit"]["success"]["mean"] == 1.0
    assert summary["revisit"]["spl"]["mean"] == pytest.approx((1.0 + 2.0 / 4.0) / 2)
    assert aggregate([a, b])["subtasks"] == summary
    plain = EpisodeResult("c", "s", (SubgoalResult(0, 3.0, (0.0, 0.0, 0.0), 1.0, 1.0, True, 2.0, 5),),
                          ((0.0, 0.0, 0.0),), (0.0,), 0, 5, 2.0)
    assert subtask_summary([plain]) is None and "subtasks" not in aggregate([plain])


def _seen_pose(sim, rng):
    """An object of house 4 and a pose that shows it well."""
    sim.load_scene("house_00004")
    graph = sim.scene_graph()
    for i in sorted(goal_candidates(sim)):
        image = render_goal_image(sim, graph.object(i), rng, 0.05)
        if image is not None:
            return graph.object(i), image.pose
    raise AssertionError("no object with a view")


@pytest.mark.parametrize("memory, remembers", [("objects", True), ("map", False), ("none", False)])
def test_frontier_memory_knows_a_target_seen_before(sim, memory, remembers) -> None:
    obj, pose = _seen_pose(sim, np.random.default_rng(0))
    other = next(o for o in sim.scene_graph().objects if o.category and o.category != obj.category)
    goals = (Goal(position=pose.position, radius=1.0, category=other.category, object_id=other.instance_id),
             Goal(position=pose.position, radius=1.0, category=obj.category, object_id=obj.instance_id))
    agent = FrontierAgent(sim, 0, FrontierAgentConfig(memory=memory))
    agent.reset(GoalSpec("e", "", goals, pose.position, kind="lifelong"))
    obs = sim.set_state(pose)
    obs.subgoal = 0
    agent.act(obs)
    first_map = agent.map
    away = sim.set_state(AgentState(pose.position, pose.heading + math.pi))  # the object is behind the agent now
    assert not np.any(away.semantic == obj.instance_id)
    away.subgoal = 1
    agent.act(away)
    assert (agent._target_id == obj.instance_id) == remembers
    assert (agent.map is first_map) == (memory != "none")  # "none" starts a fresh map per sub-goal


def test_random_frontier_agent_is_deterministic_per_episode(sim, lifelong_episode) -> None:
    def run(seed: int) -> list:
        agent = FrontierAgent(sim, seed, FrontierAgentConfig(frontier_choice="random", memory="none"))
        return list(run_episode(sim, agent, lifelong_episode, max_steps=60).trajectory)

    assert run(3) == run(3)


@pytest.mark.parametrize("kind, field, message", [
    ("image", "image_pose", "image goal without its image"),
    ("description", "facts", "description goal without its checked claims"),
])
def test_eval_refuses_goals_missing_what_they_show(tmp_path, lifelong_episode, kind, field, message) -> None:
    from dataclasses import replace

    from navmem.episode import save_episodes
    from navmem.errors import NavmemError
    from navmem.eval.runner import EvalConfig, evaluate

    subs = [dict(s) for s in lifelong_episode.info["subtasks"]]
    subs[1]["kind"] = kind
    subs[1].pop(field, None)
    if kind == "description":
        subs[1]["facts"] = {}
    broken = replace(lifelong_episode, info={**lifelong_episode.info, "subtasks": subs})
    save_episodes(tmp_path / "e.json.gz", [broken])
    with pytest.raises(NavmemError, match=message):
        evaluate(tmp_path / "e.json.gz", tmp_path / "run", EvalConfig("oracle"))
    assert not (tmp_path / "run").exists()


def test_cli_samples_both_tasks_and_eval_scores_them(tmp_path, capsys) -> None:
    import json

    from navmem.cli.main import main

    assert main(["episodes", "--task", "objectnav", "--houses", "4", "--per-house", "2", "--size", "64",
                 "--out", str(tmp_path / "on")]) == 0
    assert main(["episodes", "--task", "lifelong", "--houses", "4", "--per-house", "1", "--subtasks", "3",
                 "--size", "64", "--out", str(tmp_path / "ll")]) == 0
    assert "wrote 1/1 lifelong episodes" in capsys.readouterr().out
    assert main(["eval", "--agent", "oracle", "--episodes", str(tmp_path / "ll" / "episodes.json.gz"),
                 "--out", str(tmp_path / "run"), "--size", "64", "--max-steps", "2000", "--report-samples", "0"]) == 0
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["success_rate"] == 1.0 and metrics["subtasks"]["all"]["count"] == 3
    assert "first visit" in (tmp_path / "run" / "report.md").read_text()


class _Spinner:
    def reset(self, goal: GoalSpec) -> None:
        pass

    def act(self, obs) -> Action:
        return Action.TURN_LEFT


def test_a_subgoal_budget_ends_a_lost_subtask_and_the_next_begins(sim, lifelong_episode) -> None:
    result = run_episode(sim, _Spinner(), lifelong_episode, max_steps=100, max_steps_per_subgoal=7)
    assert [s.steps for s in result.subgoals] == [7, 7, 7] and result.steps == 21
    assert not any(s.stopped or s.success for s in result.subgoals)
    capped = run_episode(sim, _Spinner(), lifelong_episode, max_steps=10, max_steps_per_subgoal=7)
    assert [s.steps for s in capped.subgoals] == [7, 3, 0] and not capped.subgoals[2].attempted


def test_run_keys_of_runs_without_a_subgoal_budget_are_unchanged() -> None:
    from navmem.eval.config import EvalConfig, run_config_record

    plain = run_config_record(EvalConfig("oracle"), "0" * 64, 1)
    capped = run_config_record(EvalConfig("oracle", max_steps_per_subgoal=500), "0" * 64, 1)
    assert "max_steps_per_subgoal" not in plain and capped["max_steps_per_subgoal"] == 500
    assert plain["run_key"] != capped["run_key"]
    # the key as it was computed before the field existed: the same fields, the same hash
    import hashlib
    import json

    old_fields = ("agent", "checkpoint", "checkpoint_sha256", "options", "seed", "max_steps", "sim", "episodes_sha256")
    text = json.dumps({k: json.loads(json.dumps(plain))[k] for k in old_fields}, sort_keys=True, separators=(",", ":"))
    assert plain["run_key"] == hashlib.sha256(text.encode()).hexdigest()[:16]
