"""The hierarchical-memory agent closed-loop in the embedded simulator (tiny random policy, and a checkpoint)."""

from __future__ import annotations

import pytest

from navmem.agents.base import GoalSpec
from navmem.agents.hiermem import HierMemAgent, build_hiermem_agent
from navmem.episode import Episode
from navmem.errors import NavmemError
from navmem.sim.base import Action, SimConfig

generate = pytest.importorskip("navmem.scene.generate")
embedded = pytest.importorskip("navmem.sim.embedded")

from navmem.data.pipelines.moveto import MoveToConfig, sample_moveto  # noqa: E402

SIZE = 48


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return sample_moveto([14], 2, 1, seed=5, config=MoveToConfig(size=SIZE)).episodes


@pytest.fixture(scope="module")
def chain() -> Episode:
    return sample_moveto([14], 1, 3, seed=11, config=MoveToConfig(size=SIZE)).episodes[0]


@pytest.fixture(scope="module")
def sim():
    s = embedded.EmbeddedSimulator(SimConfig(width=SIZE, height=SIZE))
    yield s
    s.close()


def _run(agent: HierMemAgent, sim, episode: Episode, steps: int, switch_at: int | None = None) -> list[Action]:
    obs = sim.reset(episode)
    agent.reset(GoalSpec.from_episode(episode))
    actions = []
    for step in range(steps):
        index = 1 if switch_at is not None and step >= switch_at else 0
        obs.subgoal, obs.instruction = index, episode.goals[index].instruction
        action = agent.act(obs)
        assert isinstance(action, Action)
        actions.append(action)
        # keep walking whatever the random policy says, so the memory sees a changing view
        obs = sim.step(Action.TURN_LEFT if action == Action.STOP else action)
    return actions


def test_tiny_agent_runs_deterministically_with_one_tower_call_a_step(sim, episodes) -> None:
    agent = build_hiermem_agent(sim, seed=0, checkpoint=None, options={"window": "2", "long_term": "3"})
    first = _run(agent, sim, episodes[0], 8)
    assert agent.stats["steps"] == 8 and agent.state.num_frames == 8
    st = agent.state.stats
    assert st.vision_frames == 8 and st.full_vision_frames == sum(range(1, 9))
    again = _run(build_hiermem_agent(sim, seed=0, checkpoint=None, options={"window": "2", "long_term": "3"}),
                 sim, episodes[0], 8)  # fmt: skip
    assert first == again
    # a second episode starts from an empty memory
    _run(agent, sim, episodes[1], 3)
    assert agent.state.num_frames == 3 and agent.stats["episodes"] == 2


def test_subgoal_change_keeps_memory_and_swaps_instruction(sim, chain) -> None:
    agent = build_hiermem_agent(sim, seed=1, checkpoint=None, options={})
    _run(agent, sim, chain, 6, switch_at=3)
    assert agent.state.num_frames == 6
    changed = chain.goals[0].instruction != chain.goals[1].instruction
    assert agent.stats["instruction_changes"] == int(changed)
    assert agent.state._instruction == (chain.goals[1].instruction or chain.instruction)


def test_agent_from_a_checkpoint_acts_like_the_saved_policy(sim, episodes, tmp_path) -> None:
    from navmem.policies.hiermem.checkpoint import save_checkpoint

    built = build_hiermem_agent(sim, seed=3, checkpoint=None, options={})
    save_checkpoint(built.policy, tmp_path / "ckpt")
    loaded = build_hiermem_agent(sim, seed=0, checkpoint=str(tmp_path / "ckpt"), options={"device": "cpu"})
    assert _run(built, sim, episodes[1], 5) == _run(loaded, sim, episodes[1], 5)


def test_bad_options_and_order_are_clear_errors(sim, episodes, tmp_path) -> None:
    with pytest.raises(NavmemError, match=r"agent 'hiermem': --set temperature=1: unknown key \(valid keys: device, "):
        build_hiermem_agent(sim, 0, None, {"temperature": "1"})
    with pytest.raises(NavmemError, match="--set window=eight: expected an integer, got 'eight'"):
        build_hiermem_agent(sim, 0, None, {"window": "eight"})
    with pytest.raises(NavmemError, match="missing: no such directory"):
        build_hiermem_agent(sim, 0, str(tmp_path / "missing"), {})
    agent = build_hiermem_agent(sim, 0, None, {})
    obs = sim.reset(episodes[0])
    with pytest.raises(NavmemError, match="before agent.reset"):
        agent.act(obs)
    agent.reset(GoalSpec.from_episode(episodes[0]))
    obs.subgoal = 4
    with pytest.raises(NavmemError, match="sub-goal 4 out of range"):
        agent.act(obs)


def test_stop_threshold_stops_when_p_stop_reaches_it_else_the_likeliest_move(sim, episodes, tmp_path) -> None:
    """Against the softmax of the same logits: STOP iff P(stop) >= T, otherwise the argmax over the three moves."""
    import torch

    from navmem.policies.hiermem.checkpoint import save_checkpoint

    plain = build_hiermem_agent(sim, seed=2, checkpoint=None, options={})
    save_checkpoint(plain.policy, tmp_path / "ckpt")
    _run(plain, sim, episodes[0], 6)
    probs = plain.last_logits.float().softmax(-1)
    p_stop = float(probs[Action.STOP])
    best_move = Action(int(torch.argmax(probs[1:])) + 1)
    for threshold, expected in ((p_stop, Action.STOP), (min(1.0, p_stop * 1.01 + 1e-6), best_move)):
        agent = build_hiermem_agent(sim, seed=0, checkpoint=str(tmp_path / "ckpt"),
                                    options={"stop_threshold": repr(threshold)})  # fmt: skip
        assert agent._choose(plain.last_logits) == expected
    # a threshold above every P(stop) never stops; the rest of the choice is the plain argmax's whenever it moves
    never = build_hiermem_agent(sim, seed=2, checkpoint=None, options={"stop_threshold": "1"})
    assert Action.STOP not in _run(never, sim, episodes[0], 6)
    for bad, words in (("0", "stop_threshold must lie in"), ("1.5", "stop_threshold must lie in"),
                       ("nan", "stop_threshold=nan: expected a finite number"),
                       ("half", "stop_threshold=half: expected a finite number")):
        with pytest.raises(NavmemError, match=words):
            build_hiermem_agent(sim, 0, None, {"stop_threshold": bad})


def test_sampling_draws_from_the_policys_probabilities_seeded_by_episode(sim, episodes) -> None:
    """`sample=true`: frequencies follow the softmax (over the moves alone under a threshold); the draws
    depend only on (seed, episode id)."""
    import torch

    logits = torch.tensor([0.0, 1.0, 0.5, -1.0])
    probs = logits.softmax(-1)

    def draws(seed: int, episode: Episode, options: dict[str, str], n: int = 4000) -> list[Action]:
        agent = build_hiermem_agent(sim, seed=seed, checkpoint=None, options={"sample": "true", **options})
        agent.reset(GoalSpec.from_episode(episode))
        return [agent._choose(logits) for _ in range(n)]

    got = draws(3, episodes[0], {})
    share = torch.tensor([got.count(a) for a in Action]) / len(got)
    assert (share - probs).abs().max() < 0.03
    assert got == draws(3, episodes[0], {}) != draws(3, episodes[1], {}) != draws(4, episodes[1], {})
    moves = draws(3, episodes[0], {"stop_threshold": "0.9"})
    share = torch.tensor([moves.count(a) for a in Action]) / len(moves)
    assert share[Action.STOP] == 0 and (share[1:] - probs[1:] / probs[1:].sum()).abs().max() < 0.03
    assert set(draws(3, episodes[0], {"stop_threshold": "0.1"}, n=20)) == {Action.STOP}  # P(stop) 0.21 >= 0.1
    with pytest.raises(NavmemError, match="sample"):
        build_hiermem_agent(sim, 0, None, {"sample": "maybe"})
