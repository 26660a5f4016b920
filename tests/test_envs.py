"""gymnasium ids: every id makes, passes gymnasium's checker without a warning, and runs in an AsyncVectorEnv."""

from __future__ import annotations

import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import navmem.envs

SMALL = {"houses": "0:1", "per_house": 1, "width": 24, "height": 24, "max_steps": 12}
MAP = Path(__file__).resolve().parents[1] / ".." / "shared" / "ref" / "habitat-sim-test-assets" / \
    "van-gogh-room_topdown_binary.npy"


@pytest.mark.parametrize("env_id", navmem.envs.IDS)
def test_every_id_makes_and_passes_the_checker_without_warnings(env_id: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, **SMALL)
        check_env(env.unwrapped, skip_render_check=True)
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        episode = env.unwrapped.episode
        image_first = episode.info.get("subtasks", [{}])[0].get("kind") == "image"
        assert obs["instruction"] and obs["has_goal_image"] == int(image_first)
        _, _, _, _, info = env.step(1)
        assert "distance_to_goal" in info
        env.close()


def test_the_module_colon_id_form_needs_no_import() -> None:
    env = gym.make("navmem.envs:navmem/PointGoal-v0", **SMALL)
    assert env.reset(seed=1)[0]["instruction"] == "go to the goal point"
    env.close()


@pytest.mark.skipif(not MAP.is_file(), reason="shared/ref is absent")
def test_point_goals_on_a_real_floor_plan() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make("navmem/PointGoal-v0", floor_plan=str(MAP), per_house=2, width=8, height=8)
        check_env(env.unwrapped, skip_render_check=True)
        env.close()


def _make() -> gym.Env:
    import navmem.envs  # noqa: F401 - a spawned worker registers the ids itself

    return gym.make("navmem/MoveTo-v0", **SMALL)


def test_async_vector_env_with_two_envs_runs() -> None:
    # spawn, not fork: a forked pytest worker that holds torch's OpenMP threads can deadlock in the child
    envs = gym.vector.AsyncVectorEnv([_make, _make], context="spawn")
    try:
        obs, _ = envs.reset(seed=0)
        assert obs["rgb"].shape == (2, 24, 24, 3)
        for _ in range(14):  # past max_steps: the vector env resets its envs itself
            obs, reward, terminated, truncated, _ = envs.step(np.array([1, 2]))
        assert reward.shape == (2,) and obs["position"].shape == (2, 3)
    finally:
        envs.close()


def test_lifelong_env_moves_on_at_every_stop_and_shows_image_goals() -> None:
    env = gym.make("navmem/Lifelong-v0", houses="4:5", split="val_unseen", min_subtasks=3, max_subtasks=3,
                   width=48, height=48, max_steps=50)
    obs, info = env.reset(seed=0)
    episode = env.unwrapped.episode
    kinds = [s["kind"] for s in episode.info["subtasks"]]
    for j, kind in enumerate(kinds):
        assert info["subgoal"] == j and obs["has_goal_image"] == int(kind == "image")
        obs, _, terminated, _, info = env.step(0)  # STOP, far from the goal: a failure, but the episode goes on
        assert terminated == (j == len(kinds) - 1)
    env.close()
