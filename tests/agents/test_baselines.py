"""Baseline agents: random action statistics, factory, and closed-loop oracle / frontier runs."""

from __future__ import annotations

import numpy as np
import pytest

from navmem.agents.base import GoalSpec
from navmem.agents.baselines import RandomAgent
from navmem.agents.factory import ACCEPTED_NAMES, AGENT_NAMES, build_agent, canonical_name
from navmem.agents.frontier import FrontierAgent, category_of_instruction
from navmem.episode import Episode, Goal
from navmem.errors import NavmemError
from navmem.sim.base import Action, AgentState, Observation


def _episode(episode_id: str = "e0") -> Episode:
    return Episode(episode_id, "house_00004", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0),
                   (Goal((1.0, 0.0, 1.0), instruction="move to the sofa"),), "move to the sofa")


def _obs() -> Observation:
    z = np.zeros((4, 4))
    return Observation(z.astype(np.uint8), z.astype(np.float32), z.astype(np.int32), AgentState((0.0, 0.0, 0.0), 0.0))


def test_random_action_distribution() -> None:
    agent = RandomAgent(seed=3, p_stop=0.05)
    agent.reset(GoalSpec.from_episode(_episode()))
    n = 12000
    counts = np.bincount([int(agent.act(_obs())) for _ in range(n)], minlength=4) / n
    assert counts[Action.STOP] == pytest.approx(0.05, abs=0.01)
    for a in (Action.MOVE_FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT):
        assert counts[a] == pytest.approx(0.95 / 3, abs=0.02)


def test_random_is_seeded_per_episode() -> None:
    def actions(seed: int, episode_id: str, warmup: str | None = None) -> list[int]:
        agent = RandomAgent(seed=seed)
        if warmup is not None:  # an earlier episode must not change this one's actions
            agent.reset(GoalSpec.from_episode(_episode(warmup)))
            [agent.act(_obs()) for _ in range(17)]
        agent.reset(GoalSpec.from_episode(_episode(episode_id)))
        return [int(agent.act(_obs())) for _ in range(50)]

    assert actions(1, "a") == actions(1, "a", warmup="z")
    assert actions(1, "a") != actions(1, "b")
    assert actions(1, "a") != actions(2, "a")


def test_factory_names_and_error() -> None:
    assert AGENT_NAMES == ("random", "oracle", "frontier", "frontier-memory", "frontier-random", "astra", "hiermem",
                           "remote")
    assert ACCEPTED_NAMES == (*AGENT_NAMES, "vlm") and canonical_name("vlm") == "astra"
    assert isinstance(build_agent("random", None, 0), RandomAgent)
    with pytest.raises(NavmemError, match=r"random, oracle, frontier.*\(vlm is an alias of astra\)"):
        build_agent("greedy", None, 0)


def test_category_of_instruction() -> None:
    assert category_of_instruction("move to the coffee table") == "coffee table"
    assert category_of_instruction("Move to the TV.") == "tv"


# --- closed loop on generated houses --------------------------------------------------------------

generate = pytest.importorskip("navmem.scene.generate")
embedded = pytest.importorskip("navmem.sim.embedded")
rollout = pytest.importorskip("navmem.eval.rollout")
metrics = pytest.importorskip("navmem.tasks.metrics")

from navmem.data.pipelines.moveto import MoveToConfig, sample_moveto  # noqa: E402
from navmem.sim.base import SimConfig  # noqa: E402

SIZE = 96


@pytest.fixture(scope="module")
def episodes() -> tuple[list[Episode], list[Episode]]:
    config = MoveToConfig(size=SIZE)
    single = sample_moveto([4, 9], 2, 1, seed=11, config=config).episodes
    chain = sample_moveto([9], 1, 3, seed=11, config=config).episodes
    return single, chain


@pytest.fixture(scope="module")
def sim(episodes):  # created after sampling, so one simulator renders at a time
    s = embedded.EmbeddedSimulator(SimConfig(width=SIZE, height=SIZE))
    yield s
    s.close()


def test_oracle_succeeds_single_and_chained(sim, episodes) -> None:
    single, chain = episodes
    assert single and chain
    agent = build_agent("oracle", sim, 0)
    for episode in single + chain:
        result = rollout.run_episode(sim, agent, episode)
        assert metrics.success(result), episode.episode_id
        assert metrics.spl(result) >= 0.9


def test_oracle_heads_for_the_nearest_view_point_of_an_object_goal(sim, tmp_path) -> None:
    """ObjectNav and GOAT goals have many targets; read from habitat's layouts a goal's `position` is its
    first instance's, not the nearest view point: the oracle still walks the shortest path to the nearest."""
    from navmem.episode import save_episodes
    from navmem.interop.convert import convert, read
    from navmem.tasks.lifelong import LifelongTaskConfig, sample_lifelong
    from navmem.tasks.objectnav import ObjectNavConfig, sample_objectnav

    own = {"objectnav": sample_objectnav([4, 9], 2, 0, ObjectNavConfig(size=SIZE)).episodes,
           "goat": sample_lifelong([9], 1, seed=2, config=LifelongTaskConfig(size=SIZE, min_subtasks=3,
                                                                             max_subtasks=3)).episodes}
    episodes = []
    for fmt, sampled in own.items():
        (tmp_path / fmt).mkdir()
        save_episodes(tmp_path / fmt / "episodes.json.gz", sampled)
        convert(tmp_path / fmt, tmp_path / f"{fmt}_out", "navmem", fmt)
        (top,) = (tmp_path / f"{fmt}_out").glob("*.json.gz")
        episodes += read(top, fmt).episodes
    assert any(e.goals[0].position not in e.goals[0].view_points for e in episodes)
    agent = build_agent("oracle", sim, 0)
    for episode in episodes:
        result = rollout.run_episode(sim, agent, episode, max_steps=3000)
        assert all(s.success for s in result.subgoals), episode.episode_id
        # every sub-goal's path is about its shortest one: to the nearest target, not to goal.position
        assert all(s.spl >= 0.8 for s in result.subgoals), [s.spl for s in result.subgoals]


def test_frontier_reaches_goals_without_the_goal_position(sim, episodes) -> None:
    single, _ = episodes
    agent = build_agent("frontier", sim, 0)
    assert isinstance(agent, FrontierAgent)
    wins = 0
    detected = 0
    for episode in single:
        # Hide the true goal from the agent: it may only read the instruction.
        blind = Episode(episode.episode_id, episode.scene_id, episode.start_position, episode.start_rotation,
                        tuple(Goal((1e6, 0.0, 1e6), g.radius, g.instruction) for g in episode.goals),
                        episode.instruction)
        obs = sim.reset(episode)
        agent.reset(GoalSpec.from_episode(blind))
        steps = 0
        while steps < 250:
            obs.instruction, obs.subgoal = episode.goals[0].instruction, 0
            action = agent.act(obs)
            steps += 1
            if action == Action.STOP:
                break
            obs = sim.step(action)
        goal = episode.goals[0]
        wins += action == Action.STOP and sim.geodesic_distance(obs.state.position, goal.position) <= goal.radius
        detected += agent.stats["detections"] >= 1
    assert detected == len(single)  # A.1 goals are visible from the start: the detector must see each
    # Measured over 100 val_unseen episodes the rate is ~0.9 (see the report); a handful here only
    # guards against a broken agent without depending on which houses the generator builds.
    assert wins >= len(single) // 2


def test_a_kept_map_forgets_the_obstacles_it_guessed_from_collisions() -> None:
    from navmem.sim.base import SimConfig
    from navmem.sim.occupancy import OCCUPIED, UNKNOWN, OccupancyMap

    omap = OccupancyMap((0.0, 0.0, 0.0), SimConfig())
    omap.mark_occupied(1.0, 1.0)
    r, c = omap.world_to_cell(1.0, 1.0)
    assert omap.grid[int(r), int(c)] == OCCUPIED and omap.blocked()[int(r), int(c)]
    omap.forget_bumps()
    assert omap.grid[int(r), int(c)] == UNKNOWN and not omap.blocked()[int(r), int(c)]
