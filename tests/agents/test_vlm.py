"""The compressed-memory agent closed-loop in the embedded simulator.

Two kinds of runs: with the tiny random navigator (valid actions, memory and counters consistent,
no crash), and with its decisions replaced by a scripted answer naming the true goal, which checks
the coordinate convention, snapping, both local planners and the stop rule independently of what
the random model says.
"""

from __future__ import annotations

import math

import pytest

from navmem.agents.vlm import VLMAgent, VLMAgentConfig, build_vlm_agent
from navmem.errors import NavmemError
from navmem.policies.astra.memory import Decision
from navmem.policies.coordinates import format_answer, world_to_map
from navmem.sim.base import Action, SimConfig
from navmem.agents.base import GoalSpec
from navmem.tasks.episode import Episode, Goal

generate = pytest.importorskip("navmem.scene.generate")
embedded = pytest.importorskip("navmem.sim.embedded")
rollout = pytest.importorskip("navmem.eval.rollout")

from navmem.data.moveto import MoveToConfig, sample_moveto  # noqa: E402

SIZE = 96  # at rate 4 a 96x96 frame is 4 visual tokens


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return sample_moveto([14], 2, 1, seed=5, config=MoveToConfig(size=SIZE)).episodes


@pytest.fixture(scope="module")
def sim(episodes):
    s = embedded.EmbeddedSimulator(SimConfig(width=SIZE, height=SIZE))
    yield s
    s.close()


@pytest.fixture(scope="module")
def agent(sim) -> VLMAgent:
    return build_vlm_agent(sim, seed=0, rate=4, decide_every=4, max_frames=12, max_new_tokens=8)


def _script(agent: VLMAgent, answer: str) -> list[int]:
    """Make every decision return `answer` (token ids), keeping the memory bookkeeping real."""
    ids = agent.tokenizer(answer + "<|im_end|>", add_special_tokens=False)["input_ids"]
    calls: list[int] = []

    def decide(query, max_new_tokens=32):
        calls.append(agent.memory.num_frames)
        return Decision(token_ids=list(ids), logits=None)  # type: ignore[arg-type]

    agent.memory.decide = decide  # type: ignore[method-assign]
    return calls


def test_random_model_runs_closed_loop(agent, sim, episodes) -> None:
    episode = episodes[0]
    obs = sim.reset(episode)
    agent.reset(GoalSpec.from_episode(episode))
    actions = []
    for step in range(20):
        obs.instruction, obs.subgoal = episode.goals[0].instruction, 0
        action = agent.act(obs)
        assert isinstance(action, Action)
        actions.append(action)
        if action == Action.STOP:
            break
        obs = sim.step(action)
    st = agent.stats
    assert st["steps"] == len(actions)
    assert st["decisions"] >= math.ceil(len(actions) / 4)
    assert st["parsed"] + st["parse_failures"] == st["decisions"]
    assert st["explore_steps"] + st["plan_steps"] + (actions[-1] == Action.STOP) == len(actions)
    # the cap of 12 frames with chunk 3: at the 13th frame the memory drops to 9, then regrows
    n = len(actions)
    assert agent.memory.num_frames == (n if n <= 12 else 9 + (n - 13) % 4)
    assert agent.memory.cache.get_seq_length() == agent.memory.context_tokens


@pytest.mark.parametrize("planner", ["follower", "map"])
def test_scripted_target_answer_reaches_goal_and_stops(sim, episodes, planner) -> None:
    agent = build_vlm_agent(sim, seed=0, rate=4, decide_every=6, max_frames=60, planner=planner)
    episode = episodes[1]
    goal = episode.goals[0]
    x, y = world_to_map(goal.position)
    calls = _script(agent, format_answer("target", x, y))
    result = rollout.run_episode(sim, agent, episode, max_steps=250)
    assert calls, "no decision was asked"
    assert agent.stats["parse_failures"] == 0 and agent.stats["targets_named"] == agent.stats["decisions"]
    position = sim.state().position
    assert math.hypot(position[0] - goal.position[0], position[2] - goal.position[2]) <= goal.radius
    assert result.subgoals[0].stopped and result.subgoals[0].success


def test_unparseable_answer_explores_and_is_counted(sim, episodes) -> None:
    agent = build_vlm_agent(sim, seed=0, rate=4, decide_every=3, max_frames=30)
    _script(agent, "I am not sure where to go.")
    episode = episodes[0]
    obs = sim.reset(episode)
    agent.reset(GoalSpec.from_episode(episode))
    for _ in range(9):
        obs.instruction, obs.subgoal = episode.goals[0].instruction, 0
        action = agent.act(obs)
        assert action != Action.STOP
        obs = sim.step(action)
    assert agent.stats["parse_failures"] == agent.stats["decisions"] >= 3
    assert agent.stats["explore_steps"] == 9


def test_bad_config_and_order_are_clear_errors(sim, episodes) -> None:
    with pytest.raises(NavmemError, match="planner"):
        build_vlm_agent(sim, rate=4, planner="teleport")
    agent = build_vlm_agent(None, rate=4, planner="map")
    obs = sim.reset(episodes[0])
    with pytest.raises(NavmemError, match="reset"):
        agent.act(obs)
    bad = build_vlm_agent(None, rate=4, planner="follower")
    bad.reset(episodes[0])
    _script(bad, format_answer("frontier", 0.0, 0.0))
    with pytest.raises(NavmemError, match="follower"):
        bad.act(obs)
    blind = Episode("x", episodes[0].scene_id, episodes[0].start_position, episodes[0].start_rotation,
                    (Goal((0.0, 0.0, 0.0)),), "go")
    agent.reset(GoalSpec.from_episode(blind))
    obs.subgoal = 3
    with pytest.raises(NavmemError, match="sub-goal 3"):
        agent.act(obs)
    assert VLMAgentConfig().max_frames == 500


def test_lifelong_chain_keeps_memory_across_subgoals(sim) -> None:
    chain = sample_moveto([14], 1, 3, seed=11, config=MoveToConfig(size=SIZE)).episodes[0]
    agent = build_vlm_agent(sim, seed=0, rate=4, decide_every=8, max_frames=None)
    answers = {i: format_answer("target", *world_to_map(g.position)) for i, g in enumerate(chain.goals)}
    seen: list[tuple[int, int]] = []

    def decide(query, max_new_tokens=32):
        seen.append((agent._subgoal, agent.memory.num_frames))
        ids = agent.tokenizer(answers[agent._subgoal] + "<|im_end|>", add_special_tokens=False)["input_ids"]
        return Decision(token_ids=list(ids), logits=None)  # type: ignore[arg-type]

    agent.memory.decide = decide  # type: ignore[method-assign]
    result = rollout.run_episode(sim, agent, chain, max_steps=400)
    assert [s.success for s in result.subgoals] == [True] * len(chain.goals)
    # one memory for the whole chain: every step's frame is still there, and each new
    # instruction rebuilt the cache once (set_prefix) instead of starting over
    assert agent.memory.num_frames == result.steps
    distinct = len({g.instruction for g in chain.goals})
    assert agent.memory.rebuilds == sum(
        1 for a, b in zip(chain.goals, chain.goals[1:]) if a.instruction != b.instruction
    ) and distinct >= 1
    assert sorted({s for s, _ in seen}) == list(range(len(chain.goals)))
