"""gymnasium ids for navmem's tasks: ``import navmem.envs``, then ``gymnasium.make("navmem/MoveTo-v0")``.

(Or, without the import, ``gymnasium.make("navmem.envs:navmem/MoveTo-v0")``: gymnasium imports the
module named before the colon.) Registration lives here rather than in ``navmem/__init__`` so the
CLI does not pay gymnasium's import for every verb.

| id | episodes |
| --- | --- |
| ``navmem/MoveTo-v0`` | VLMB/R-Nav move-to (Move-to-Anything, A.1): "move to the X", 3 m radius |
| ``navmem/MoveToChain-v0`` | composed move-to chains of ``segments`` sub-goals (3 by default) |
| ``navmem/PointGoal-v0`` | geodesic point goals on a house, or on a real floor plan (``floor_plan=PATH.npy``) |
| ``navmem/ObjectNav-v0`` | find a category by name (open vocabulary), 1 m of a view point (`tasks/objectnav.py`) |
| ``navmem/Lifelong-v0`` | GOAT-style sub-tasks in a row: category, description and image goals (`tasks/lifelong.py`) |

Each takes ``houses`` ("A:B" seeds), ``split`` (train, val_unseen or all), ``per_house``, ``seed``
and ``width``/``height``/``max_steps``; or ``episodes=PATH`` (a navmem episodes file) for any of
them. Episodes are sampled once, when the environment is made.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym

from navmem.errors import NavmemError
from navmem.sim.base import SimConfig

IDS = ("navmem/MoveTo-v0", "navmem/MoveToChain-v0", "navmem/PointGoal-v0", "navmem/ObjectNav-v0",
       "navmem/Lifelong-v0")


def _houses(houses: str, split: str) -> list[int]:
    from navmem.scene.splits import houses_of_split, parse_house_range

    seeds = houses_of_split(list(parse_house_range(houses)), split)
    if not seeds:
        raise NavmemError(f"houses {houses!r} hold no {split} house")
    return seeds


def _env(episodes: list[Any], config: SimConfig, max_steps: int, seed: int | None, render_mode: str | None,
         simulator: Any = None) -> Any:
    from navmem.sim.env import NavmemEnv

    return NavmemEnv(episodes, config, seed=seed, max_steps=max_steps, simulator=simulator, render_mode=render_mode)


def make_moveto(houses: str = "0:10", split: str = "train", per_house: int = 2, segments: int = 1, seed: int = 0,
                width: int = 128, height: int = 128, max_steps: int = 500, episodes: str | None = None,
                render_mode: str | None = None) -> Any:
    """A `NavmemEnv` over move-to episodes (sampled, or read from `episodes`)."""
    from navmem.data.pipelines.moveto import MoveToConfig, sample_moveto
    from navmem.episode import load_episodes

    config = SimConfig(width=int(width), height=int(height))
    if episodes is not None:
        chosen = load_episodes(Path(episodes))
    else:
        chosen = sample_moveto(_houses(houses, split), int(per_house), int(segments), int(seed),
                               MoveToConfig(size=min(int(width), int(height)))).episodes
    return _env(chosen, config, int(max_steps), int(seed), render_mode)


def make_chain(segments: int = 3, **kwargs: Any) -> Any:
    """`make_moveto` with chained sub-goals."""
    return make_moveto(segments=int(segments), **kwargs)


def make_pointgoal(houses: str = "0:10", split: str = "train", per_house: int = 2, seed: int = 0,
                   floor_plan: str | None = None, cell_size: float = 0.1, width: int = 128, height: int = 128,
                   max_steps: int = 500, radius: float = 1.0, render_mode: str | None = None) -> Any:
    """A `NavmemEnv` over geodesic point goals on houses, or on one floor plan (blank images there)."""
    from navmem.tasks.pointgoal import sample_pointgoal

    config = SimConfig(width=int(width), height=int(height))
    if floor_plan is not None:
        from navmem.sim.floorplan import FloorPlanSimulator

        sim = FloorPlanSimulator.from_map(Path(floor_plan), float(cell_size), config)
        return _env(sample_pointgoal(sim, int(per_house), int(seed), radius=float(radius)), config, int(max_steps),
                    int(seed), render_mode, simulator=sim)
    from navmem.scene.house import scene_id_for_seed
    from navmem.sim.embedded import navigation_factory

    sim = navigation_factory(config)()
    chosen = []
    for house in _houses(houses, split):
        sim.load_scene(scene_id_for_seed(house))
        chosen += sample_pointgoal(sim, int(per_house), int(seed) + int(house), radius=float(radius))
    sim.close()
    return _env(chosen, config, int(max_steps), int(seed), render_mode)


def make_objectnav(houses: str = "0:10", split: str = "train", per_house: int = 2, seed: int = 0,
                   width: int = 128, height: int = 128, max_steps: int = 500, episodes: str | None = None,
                   render_mode: str | None = None) -> Any:
    """A `NavmemEnv` over object-goal episodes (sampled, or read from `episodes`)."""
    from navmem.episode import load_episodes
    from navmem.tasks.objectnav import ObjectNavConfig, sample_objectnav

    config = SimConfig(width=int(width), height=int(height))
    chosen = load_episodes(Path(episodes)) if episodes is not None else sample_objectnav(
        _houses(houses, split), int(per_house), int(seed), ObjectNavConfig(size=min(int(width), int(height)))).episodes
    return _env(chosen, config, int(max_steps), int(seed), render_mode)


def make_lifelong(houses: str = "0:10", split: str = "train", per_house: int = 1, seed: int = 0,
                  min_subtasks: int = 5, max_subtasks: int = 10, width: int = 128, height: int = 128,
                  max_steps: int = 5000, episodes: str | None = None, render_mode: str | None = None) -> Any:
    """A `NavmemEnv` over lifelong episodes (sampled, or read from `episodes`); every STOP moves on."""
    from navmem.episode import load_episodes
    from navmem.tasks.lifelong import LifelongTaskConfig, sample_lifelong

    config = SimConfig(width=int(width), height=int(height))
    task = LifelongTaskConfig(size=min(int(width), int(height)), min_subtasks=int(min_subtasks),
                              max_subtasks=int(max_subtasks))
    chosen = load_episodes(Path(episodes)) if episodes is not None else sample_lifelong(
        _houses(houses, split), int(per_house), int(seed), task).episodes
    return _env(chosen, config, int(max_steps), int(seed), render_mode)


def register() -> None:
    """Register the ids (idempotent)."""
    entries = {"navmem/MoveTo-v0": make_moveto, "navmem/MoveToChain-v0": make_chain,
               "navmem/PointGoal-v0": make_pointgoal, "navmem/ObjectNav-v0": make_objectnav,
               "navmem/Lifelong-v0": make_lifelong}
    for env_id, factory in entries.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=f"{__name__}:{factory.__name__}", disable_env_checker=False)


register()
