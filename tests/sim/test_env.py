"""NavmemEnv: gymnasium's checker, rewards against geodesic distances, STOP, truncation, seeding."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from navmem.episode import Episode, Goal
from navmem.errors import NavmemError
from navmem.scene.house import House
from navmem.sim.base import Action, SimConfig, heading_to_quaternion
from navmem.sim.embedded import EmbeddedSimulator
from navmem.sim.env import NavmemEnv


def _episodes(house: House) -> list[Episode]:
    q = heading_to_quaternion(0.0)
    return [
        Episode("near", house.scene_id, (1.0, 0.0, 3.0), q, (Goal((1.0, 0.0, 1.0), 0.5),), "go north"),
        Episode("far", house.scene_id, (1.0, 0.0, 1.0), q, (Goal((8.0, 0.0, 6.0), 1.0),), "go far"),
        Episode("chain", house.scene_id, (1.0, 0.0, 3.0), q,
                (Goal((1.0, 0.0, 2.5), 1.0), Goal((3.0, 0.0, 3.0), 1.0)), "a; b"),
    ]


@pytest.fixture()
def env(house: House, fake_renderer) -> NavmemEnv:
    sim = EmbeddedSimulator(SimConfig(width=8, height=6), house=house, renderer_factory=fake_renderer)
    return NavmemEnv(_episodes(house), seed=0, max_steps=20, simulator=sim)


def test_gymnasium_env_checker(env: NavmemEnv) -> None:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity")  # position boxes are unbounded on purpose
        check_env(env, skip_render_check=True)


def test_rewards_are_geodesic_progress(env: NavmemEnv) -> None:
    obs, info = env.reset(options={"episode_id": "near"})
    assert env.observation_space.contains(obs) and info["episode_id"] == "near"
    start = env.sim.geodesic_distance((1.0, 0.0, 3.0), (1.0, 0.0, 1.0))
    assert info["distance_to_goal"] == pytest.approx(start)
    total = 0.0
    for _ in range(4):  # facing -z, straight at the goal
        obs, reward, terminated, truncated, info = env.step(Action.MOVE_FORWARD)
        total += reward
        assert reward == pytest.approx(0.25, abs=0.01) and not terminated and not truncated
    assert total == pytest.approx(start - info["distance_to_goal"])
    assert obs["position"] == pytest.approx(np.array([1.0, 0.0, 2.0], dtype=np.float32))
    obs, reward, terminated, _, info = env.step(np.int64(Action.STOP))
    assert terminated and not info["success"] and reward == 0.0  # 1 m away, radius 0.5
    env.reset(options={"episode_id": "near"})
    for _ in range(7):
        env.step(Action.MOVE_FORWARD)
    _, reward, terminated, _, info = env.step(Action.STOP)
    assert terminated and info["success"] and reward == pytest.approx(env.success_bonus)


def test_chained_goals_and_truncation(env: NavmemEnv) -> None:
    env.reset(options={"episode_index": 2})
    _, reward, terminated, _, info = env.step(Action.STOP)  # 0.5 m from the first goal: success, go on
    assert not terminated and info["success"] and info["subgoal"] == 1 and reward == env.success_bonus
    assert info["distance_to_goal"] == pytest.approx(2.0, abs=0.02)
    truncated = False
    for k in range(19):
        _, _, terminated, truncated, _ = env.step(Action.TURN_LEFT)
        assert not terminated
    assert truncated and k == 18


def test_seeded_episode_choice_is_deterministic(house: House, fake_renderer) -> None:
    def ids(seed: int) -> list[str]:
        sim = EmbeddedSimulator(SimConfig(width=4, height=4), house=house, renderer_factory=fake_renderer)
        e = NavmemEnv(_episodes(house), seed=seed, simulator=sim)
        return [e.reset()[1]["episode_id"] for _ in range(12)]

    assert ids(3) == ids(3)
    assert len(set(ids(3))) > 1
    assert ids(3) != ids(4) or ids(3) != ids(5)


def test_errors(house: House, env: NavmemEnv) -> None:
    with pytest.raises(NavmemError, match="reset"):
        env.step(1)
    with pytest.raises(NavmemError, match="at least one episode"):
        NavmemEnv([], simulator=env.sim)
    with pytest.raises(NavmemError, match="out of range"):
        env.reset(options={"episode_index": 9})
    env.reset()
    with pytest.raises(NavmemError, match="unknown action"):
        env.step(5)
    assert math.isfinite(env.reset()[1]["distance_to_goal"])
