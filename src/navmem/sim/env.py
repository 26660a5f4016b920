"""A gymnasium environment over the embedded simulator, for RL libraries.

Actions are `Discrete(4)` numbered as `Action`. Observations are a dict of the three images, the
agent's position (x, y, z) and heading (radians in [-pi, pi]), and the goal specification: the
current sub-goal's instruction (`Text`, printable ASCII; other characters read as "?") and a goal
image with a flag saying whether the goal is given as one (zeros otherwise). Every space is
bounded (positions within `MAX_COORDINATE` metres), so gymnasium's checker has nothing to warn of. The reward is the decrease of
the geodesic distance to the current goal, plus `success_bonus` when STOP is called inside the
goal's radius. STOP ends a single-goal episode; in a chained episode a successful STOP moves on
to the next sub-goal and only the last one (or an unsuccessful STOP) ends it; in a lifelong episode
every STOP moves on, as the evaluation harness does. Distances are to a goal's nearest target (an
object goal's view points); an image sub-goal's picture is rendered from its stored pose when it
begins (`navmem.sim.goal_geometry.goal_image`). Episodes are truncated after `max_steps` actions.

`reset(seed=...)` picks the episode with the environment's own generator, so one seed gives one
sequence of episodes; `options={"episode_index": i}` or `{"episode_id": ...}` picks one directly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from navmem.episode import MAX_COORDINATE, Episode
from navmem.errors import NavmemError
from navmem.sim.base import Action, Observation, SimConfig, Simulator
from navmem.sim.goal_geometry import goal_distance, goal_image

MAX_INSTRUCTION = 2048  # characters of instruction in an observation
CHARSET = frozenset(chr(c) for c in range(32, 127))  # printable ASCII: what every policy tokenizer reads


class NavmemEnv(gym.Env):
    """Point-goal / object-goal navigation on navmem episodes (see module doc)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        episodes: Sequence[Episode],
        config: SimConfig = SimConfig(),
        seed: int | None = None,
        max_steps: int = 500,
        success_bonus: float = 2.5,
        simulator: Simulator | None = None,
        render_mode: str | None = None,
    ) -> None:
        """Episodes to draw from; `simulator` defaults to an EmbeddedSimulator with `config`."""
        if not episodes:
            raise NavmemError("NavmemEnv needs at least one episode")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise NavmemError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        if simulator is None:
            from navmem.sim.embedded import EmbeddedSimulator

            simulator = EmbeddedSimulator(config)
        self.sim = simulator
        self.config = simulator.config
        self.episodes = list(episodes)
        self.max_steps = int(max_steps)
        self.success_bonus = float(success_bonus)
        self.render_mode = render_mode
        self._initial_seed = seed
        h, w = self.config.height, self.config.width
        self.action_space = spaces.Discrete(len(Action))
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (h, w, 3), dtype=np.uint8),
            "depth": spaces.Box(0.0, float(self.config.max_depth), (h, w), dtype=np.float32),
            "semantic": spaces.Box(-1, np.iinfo(np.int32).max, (h, w), dtype=np.int32),
            "position": spaces.Box(-MAX_COORDINATE, MAX_COORDINATE, (3,), dtype=np.float32),
            "heading": spaces.Box(-np.pi, np.pi, (1,), dtype=np.float32),
            "instruction": spaces.Text(MAX_INSTRUCTION, min_length=0, charset="".join(sorted(CHARSET))),
            "goal_image": spaces.Box(0, 255, (h, w, 3), dtype=np.uint8),
            "has_goal_image": spaces.Discrete(2),
        })
        self._no_goal_image = np.zeros((h, w, 3), np.uint8)
        self._goal_image: np.ndarray | None = None
        self.episode: Episode | None = None
        self._subgoal = 0
        self._steps = 0
        self._distance = math.inf
        self._last: Observation | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode: chosen by options, else drawn with the environment's generator."""
        if seed is None and self._initial_seed is not None:
            seed, self._initial_seed = self._initial_seed, None  # the constructor's seed seeds the first reset
        super().reset(seed=seed)
        options = options or {}
        if "episode_index" in options:
            index = int(options["episode_index"])
            if not 0 <= index < len(self.episodes):
                raise NavmemError(f"episode_index {index} out of range 0-{len(self.episodes) - 1}")
        elif "episode_id" in options:
            ids = [e.episode_id for e in self.episodes]
            if options["episode_id"] not in ids:
                raise NavmemError(f"no episode with id {options['episode_id']!r}")
            index = ids.index(options["episode_id"])
        else:
            index = int(self.np_random.integers(len(self.episodes)))
        self.episode = self.episodes[index]
        self._subgoal = 0
        self._steps = 0
        self._last = self.sim.reset(self.episode)
        self._begin_subgoal()
        return self._obs(self._last), self._info(success=False)

    def _begin_subgoal(self) -> None:
        assert self.episode is not None
        self._goal_image = goal_image(self.sim, self.episode, self._subgoal)
        self._distance = self._goal_distance()

    def step(self, action: int | Action) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply one action: (observation, reward, terminated, truncated, info)."""
        if self.episode is None:
            raise NavmemError("step before reset: call env.reset() first")
        act = Action.parse(int(action) if isinstance(action, np.ndarray) else action)
        self._last = self.sim.step(act)
        self._steps += 1
        reward, terminated, success = 0.0, False, False
        if act == Action.STOP:
            goal = self.episode.goals[self._subgoal]
            success = self._distance < goal.radius
            if success:
                reward += self.success_bonus
            lifelong = self.episode.info.get("task") == "lifelong"
            if (success or lifelong) and self._subgoal + 1 < len(self.episode.goals):
                self._subgoal += 1
                self._begin_subgoal()
            else:
                terminated = True
        else:
            new = self._goal_distance()
            if math.isfinite(new) and math.isfinite(self._distance):
                reward += self._distance - new
            self._distance = new
        truncated = not terminated and self._steps >= self.max_steps
        return self._obs(self._last), float(reward), terminated, truncated, self._info(success, self._last.collided)

    def render(self) -> np.ndarray | None:
        """The last RGB frame in "rgb_array" mode, else None."""
        if self.render_mode == "rgb_array" and self._last is not None:
            return self._last.rgb
        return None

    def close(self) -> None:
        """Release the simulator."""
        self.sim.close()

    def _goal_distance(self) -> float:
        assert self.episode is not None
        return goal_distance(self.sim, self.sim.state().position, self.episode.goals[self._subgoal])

    def _obs(self, obs: Observation) -> dict[str, np.ndarray]:
        return {
            "rgb": obs.rgb,
            "depth": obs.depth.astype(np.float32, copy=False),
            "semantic": obs.semantic.astype(np.int32, copy=False),
            "position": np.asarray(obs.state.position, dtype=np.float32),
            "heading": np.array([math.remainder(obs.state.heading, 2 * math.pi)], dtype=np.float32),
            "instruction": self._instruction(),
            "goal_image": (self._no_goal_image if self._goal_image is None else self._goal_image).copy(),
            "has_goal_image": int(self._goal_image is not None),
        }

    def _instruction(self) -> str:
        """The current sub-goal's instruction (the episode's for a single goal), as the observation space allows."""
        assert self.episode is not None
        goal = self.episode.goals[self._subgoal]
        text = goal.instruction or (self.episode.instruction if len(self.episode.goals) == 1 else "")
        return "".join(c if c in CHARSET else "?" for c in text)[:MAX_INSTRUCTION]

    def _info(self, success: bool, collided: bool = False) -> dict[str, Any]:
        assert self.episode is not None
        return {
            "episode_id": self.episode.episode_id,
            "subgoal": self._subgoal,
            "distance_to_goal": self._distance,
            "success": success,
            "collided": collided,
            "steps": self._steps,
        }
