"""The compressed-memory agent closed-loop in the embedded simulator, its options, and its checkpoints.

Two kinds of runs: with the tiny random navigator (valid actions, memory and counters consistent,
no crash), and with its decisions replaced by a scripted answer naming the true goal, which checks
the coordinate convention, snapping, both local planners and the stop rule independently of what
the random model says.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navmem.agents.base import GoalSpec
from navmem.agents.vlm import VLM_OPTIONS, Planner, VLMAgent, VLMAgentConfig, build_vlm_agent, parse_vlm_options
from navmem.episode import Episode, Goal
from navmem.errors import NavmemError
from navmem.policies.astra.memory import Decision
from navmem.policies.coordinates import format_answer, world_to_map
from navmem.sim.base import Action, SimConfig

generate = pytest.importorskip("navmem.scene.generate")
embedded = pytest.importorskip("navmem.sim.embedded")
rollout = pytest.importorskip("navmem.eval.rollout")

from navmem.data.pipelines.moveto import MoveToConfig, sample_moveto  # noqa: E402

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
    return build_vlm_agent(sim, seed=0, options={"rate": "4", "decide_every": "4", "max_frames": "12", "max_new_tokens": "8"})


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
    agent = build_vlm_agent(sim, seed=0, options={"rate": "4", "decide_every": "6", "max_frames": "60", "planner": planner})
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
    agent = build_vlm_agent(sim, seed=0, options={"rate": "4", "decide_every": "3", "max_frames": "30"})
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
    with pytest.raises(NavmemError, match="--set planner=teleport: expected one of auto, follower, map, got 'teleport'"):
        build_vlm_agent(sim, options={"rate": "4", "planner": "teleport"})
    agent = build_vlm_agent(None, options={"rate": "4", "planner": "map"})
    obs = sim.reset(episodes[0])
    with pytest.raises(NavmemError, match="reset"):
        agent.act(obs)
    bad = build_vlm_agent(None, options={"rate": "4", "planner": "follower"})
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
    agent = build_vlm_agent(sim, seed=0, options={"rate": "4", "decide_every": "8", "max_frames": "None"})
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


def test_options_are_parsed_into_typed_settings() -> None:
    config, rate = parse_vlm_options({"decide_every": "5", "max_frames": "none", "planner": "map",
                                      "reach_radius": "0.75", "instruction_in_prefix": "false", "rate": "64"})
    assert config.decide_every == 5 and config.max_frames is None and config.planner is Planner.MAP
    assert config.reach_radius == 0.75 and config.instruction_in_prefix is False and rate == 64
    assert parse_vlm_options({}) == (VLMAgentConfig(), None)
    # every config field but the map geometry is an option, and nothing else is
    from dataclasses import fields

    assert set(VLM_OPTIONS) == {f.name for f in fields(VLMAgentConfig)} - {"map"} | {"rate"}


@pytest.mark.parametrize(
    "options,message",
    [
        ({"colour": "red"}, r"agent 'astra': --set colour=red: unknown key \(valid keys: answer_mode, bank_every, "),
        ({"decide_every": "often"}, "decide_every=often: expected an integer, got 'often'"),
        ({"decide_every": "0"}, "decide_every must be >= 1"),
        ({"reach_radius": "nan"}, "reach_radius=nan: expected a finite number, got 'nan'"),
        ({"snap_distance": "-1"}, "snap_distance must be a finite number > 0"),
        ({"instruction_in_prefix": "maybe"}, r"expected a boolean \(true or false\), got 'maybe'"),
        ({"rate": "8"}, r"rate 8 is not supported; expected one of \(1, 4, 16, 64\)"),
        ({"rate": "fast"}, "rate=fast: expected an integer, got 'fast'"),
        ({"max_frames": "4", "evict_chunk": "9"}, r"evict_chunk must be in \[1, max_frames=4\]"),
    ],
    ids=["unknown", "not-int", "zero", "nan", "negative", "not-bool", "bad-rate", "rate-text", "chunk"],
)
def test_bad_options_are_one_line_errors(options, message) -> None:
    with pytest.raises(NavmemError, match=message) as err:
        parse_vlm_options(options)
    assert "\n" not in str(err.value)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from navmem.policies.astra.tiny import tiny_navigator
    from navmem.policies.factory import save_checkpoint

    path = tmp_path_factory.mktemp("vlm") / "ckpt"
    save_checkpoint(tiny_navigator(rate=4, seed=7), path)
    return path


def test_agent_from_a_checkpoint_runs_and_matches_the_saved_navigator(sim, episodes, checkpoint) -> None:
    import torch

    from navmem.policies.astra.tiny import tiny_navigator

    agent = build_vlm_agent(sim, seed=0, checkpoint=str(checkpoint), options={"decide_every": "3", "max_new_tokens": "6"})
    reference = VLMAgent(tiny_navigator(rate=4, seed=7), agent.tokenizer, sim=sim,
                         config=VLMAgentConfig(decide_every=3, max_new_tokens=6))
    assert agent.navigator.rate == 4 and agent.config.decide_every == 3
    episode = episodes[0]
    goal = GoalSpec.from_episode(episode)
    obs = sim.reset(episode)
    agent.reset(goal)
    reference.reset(goal)
    for _ in range(6):
        obs.instruction, obs.subgoal = episode.goals[0].instruction, 0
        action = agent.act(obs)
        assert action == reference.act(obs) and agent.last_answer == reference.last_answer
        if action == Action.STOP:
            break
        obs = sim.step(action)
    assert agent.stats == reference.stats and agent.stats["decisions"] >= 2
    query = torch.tensor([agent.tokenizer("Where?", add_special_tokens=False)["input_ids"]])
    assert torch.equal(agent.memory.query_logits(query), reference.memory.query_logits(query))


def test_bad_checkpoints_for_the_agent_are_one_line_errors(tmp_path, checkpoint) -> None:
    import json
    import shutil

    with pytest.raises(NavmemError, match="no such directory"):
        build_vlm_agent(None, checkpoint=str(tmp_path / "missing"))
    with pytest.raises(NavmemError, match="'rate' is for the tiny navigator"):
        build_vlm_agent(None, checkpoint=str(checkpoint), options={"rate": "16"})
    other = tmp_path / "other"
    shutil.copytree(checkpoint, other)
    meta = json.loads((other / "config.json").read_text())
    (other / "config.json").write_text(json.dumps(dict(meta, policy="hiermem")))
    with pytest.raises(NavmemError, match="is a 'hiermem' policy, not 'astra'"):
        build_vlm_agent(None, checkpoint=str(other))


def _first_decision(agent: VLMAgent, sim, episode: Episode):
    obs = sim.reset(episode)
    agent.reset(GoalSpec.from_episode(episode))
    obs.instruction, obs.subgoal = episode.goals[0].instruction, 0
    agent.act(obs)
    return obs


def test_choice_mode_reads_the_likeliest_listed_frontier(sim, episodes) -> None:
    agent = build_vlm_agent(sim, seed=0, options={"rate": "4", "max_frontiers": "4", "answer_mode": "choice",
                                                  "min_frontier_distance": "0.3", "planner": "map"})
    _script(agent, "I am not sure where to go.")
    scored: list[list[list[int]]] = []

    def score(query, continuations):
        scored.append([list(c) for c in continuations])
        return [0.0 if i == len(continuations) - 1 else -5.0 for i in range(len(continuations))]

    agent.memory.score = score  # type: ignore[method-assign]
    obs = _first_decision(agent, sim, episodes[0])
    listed = agent._candidate_frontiers(obs.state)
    assert listed and scored, "the first decision lists frontiers and scores them"
    want = format_answer("frontier", *listed[-1])
    assert agent.last_answer == want and agent.stats["chosen"] == 1 and agent.stats["parse_failures"] == 1
    assert scored[0][-1] == agent.tokenizer(want + "<|im_end|>", add_special_tokens=False)["input_ids"]
    assert agent._target is not None and not agent._target.is_target
    assert (agent._target.point[0], agent._target.point[2]) == pytest.approx(listed[-1], abs=0.005)  # 2 decimals
    # a target answer is the model's own: nothing is scored
    target = build_vlm_agent(sim, seed=0, options={"rate": "4", "max_frontiers": "4", "answer_mode": "choice"})
    x, y = world_to_map(episodes[0].goals[0].position)
    _script(target, format_answer("target", x, y))
    target.memory.score = score  # type: ignore[method-assign]
    before = len(scored)
    _first_decision(target, sim, episodes[0])
    assert len(scored) == before and target.stats["chosen"] == 0 and target._target.is_target


@pytest.mark.parametrize("margin", [3.0, -3.0])
def test_target_threshold_keeps_only_confident_target_answers(sim, episodes, margin: float) -> None:
    """P(target) is the logistic of the two kind prefixes' score margin; below the threshold the target
    answer becomes a frontier decision (the likeliest listed frontier)."""
    from navmem.policies.astra.prompt import kind_prefix_ids

    agent = build_vlm_agent(sim, seed=0, options={"rate": "4", "max_frontiers": "4", "target_threshold": "0.5",
                                                  "min_frontier_distance": "0.3", "planner": "map"})
    x, y = world_to_map(episodes[0].goals[0].position)
    _script(agent, format_answer("target", x, y))
    frontier_ids, target_ids = kind_prefix_ids(agent.tokenizer)
    assert frontier_ids[:-1] == target_ids[:-1] and frontier_ids[-1] != target_ids[-1]
    scored: list[list[list[int]]] = []

    def score(query, continuations):
        scored.append([list(c) for c in continuations])
        if [list(c) for c in continuations] == [frontier_ids, target_ids]:
            return [0.0, margin]  # log p(target) - log p(frontier) = margin
        return [0.0 if i == 0 else -5.0 for i in range(len(continuations))]

    agent.memory.score = score  # type: ignore[method-assign]
    assert agent._target_probability(None) == pytest.approx(1.0 / (1.0 + math.exp(-margin)))
    scored.clear()
    obs = _first_decision(agent, sim, episodes[0])
    assert scored[0] == [frontier_ids, target_ids]
    if margin > 0:  # confident: the model's target stands
        assert agent._target.is_target and agent.stats["targets_doubted"] == 0
    else:
        listed = agent._candidate_frontiers(obs.state)
        assert agent.stats["targets_doubted"] == 1 and not agent._target.is_target
        assert (agent._target.point[0], agent._target.point[2]) == pytest.approx(listed[0], abs=0.005)


def test_map_planner_walks_to_the_edge_nearest_a_point_beyond_its_map(sim, episodes) -> None:
    agent = build_vlm_agent(sim, seed=0, options={"rate": "4", "planner": "map"})
    _script(agent, "no")
    obs = _first_decision(agent, sim, episodes[0])
    p = obs.state.position
    far = (p[0] + 30.0, p[1], p[2] + 30.0)  # far outside anything seen after one step
    assert agent.map.plan(p, agent.map.disc_targets(np.array([[far[0], far[2]]]), 0.5),
                          allow_unknown=True) is None
    assert agent._plan(obs.state, far) is not None and agent.stats["toward_unknown"] == 1


def test_current_views_turn_in_place_then_decide_once(sim, episodes) -> None:
    agent = build_vlm_agent(sim, seed=0, options={"rate": "4", "current_views": "4", "decide_every": "40",
                                                  "bank_every": "3", "planner": "map"})
    calls = _script(agent, "no idea")  # unusable: the agent explores until the next decision is due
    banked: list[float] = []
    append = agent._append
    agent._append = lambda rgb, pose: (banked.append(pose.heading), append(rgb, pose))  # type: ignore[method-assign]
    episode = episodes[0]
    obs = sim.reset(episode)
    agent.reset(GoalSpec.from_episode(episode))
    start = obs.state.heading
    actions = []
    for _ in range(19):
        obs.instruction, obs.subgoal = episode.goals[0].instruction, 0
        actions.append(agent.act(obs))
        obs = sim.step(actions[-1])
    turns = 360 // 4 * 3 // int(sim.config.turn_deg)  # 18: to the last view at 270 degrees
    assert actions[:turns] == [Action.TURN_LEFT] * turns and agent.stats["look_steps"] == turns
    assert calls == [4], "one decision, after the four views joined the memory"
    offsets = [math.degrees(math.remainder(h - start, 2 * math.pi)) % 360 for h in banked[:4]]
    assert offsets == pytest.approx([0.0, 90.0, 180.0, 270.0], abs=1e-6)
    with pytest.raises(NavmemError, match="current_views must lie in 0..12"):
        VLMAgentConfig(current_views=20)


@pytest.mark.parametrize("answer", ["goal", "frontier", "none"])
def test_map_planner_reusing_its_fields_acts_as_one_that_always_replans(sim, episodes, answer) -> None:
    """Replanning only when the map changes near the path: the same actions, step for step."""
    runs = []
    for reuse in (False, True):
        agent = build_vlm_agent(sim, seed=0, options={"rate": "4", "decide_every": "6", "planner": "map",
                                                      "max_frontiers": "4", "answer_mode": "choice"})
        episode = episodes[1]
        if answer == "goal":
            x, y = world_to_map(episode.goals[0].position)
            _script(agent, format_answer("target", x, y))
        elif answer == "none":
            _script(agent, "no idea")  # every step explores the nearest frontier
        reset = agent.reset

        def reset_with(goal, reset=reset, agent=agent, reuse=reuse) -> None:
            reset(goal)
            agent.map.reuse_fields = reuse

        agent.reset = reset_with  # type: ignore[method-assign]
        actions: list[Action] = []
        act = agent.act
        agent.act = lambda obs, act=act, actions=actions: actions.append(act(obs)) or actions[-1]  # type: ignore[method-assign]
        rollout.run_episode(sim, agent, episode, max_steps=60)
        runs.append((actions, agent.map.reused_fields))
    (always, none_reused), (reusing, reused) = runs
    assert reusing == always and none_reused == 0
    assert reused > 0
