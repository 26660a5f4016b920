"""The frontier pipeline's settings (`FrontierConfig`), and the checks the lifelong pipeline's settings share."""

from __future__ import annotations

import math
from dataclasses import dataclass

from navmem.errors import NavmemError
from navmem.sim.base import SimConfig
from navmem.tasks.goals import GOAL_KINDS


@dataclass(frozen=True)
class FrontierConfig:
    """Settings of the frontier-subgoal pipeline (saved into every episode's info)."""

    seed: int = 0
    episodes_per_house: int = 4
    decision_interval: int = 10  # steps walked towards one sub-goal before deciding again
    p_best: float = 0.8  # probability of labelling the least-cost frontier
    max_steps: int = 300  # per episode, the initial spin included
    size: int = 64  # frame width (and height, unless `height` is set); the simulator must render at this size
    goal_kinds: tuple[str, ...] = GOAL_KINDS  # drawn round-robin, episode by episode
    min_distance: float = 3.0  # start to nearest target, geodesic metres
    max_distance: float = 15.0
    subgoal_radius: float = 0.5  # a frontier counts as reached this close
    success_radius: float = 1.0  # the target counts as reached this close
    min_frontier_distance: float = 0.75  # skip frontiers nearer than this to the agent
    min_target_fraction: float = 0.004  # of a frame's pixels, for a target to count as seen
    min_image_fraction: float = 0.02  # of the goal image's pixels
    initial_spin: bool = True
    attempts_per_episode: int = 20  # start poses tried per episode before giving it up
    map_cell: float = 0.05
    height: int = 0  # frame height when not square (e.g. size=352, height=400: 720x640's aspect); 0 = size
    current_views: int = 0  # views all around rendered at each decision (released code: 4, 90 deg apart); 0 = none

    def sim_config(self) -> SimConfig:
        """The simulator settings frames are rendered with (`size` wide, `height` or `size` tall)."""
        return SimConfig(width=self.size, height=self.height or self.size)

    def __post_init__(self) -> None:
        check_exploration_settings(self, steps="max_steps", attempts="attempts_per_episode")
        if self.episodes_per_house < 1:
            raise NavmemError(f"frontier config: episodes_per_house must be >= 1, got {self.episodes_per_house}")
        if not (math.isfinite(self.min_distance) and math.isfinite(self.max_distance)
                and 0.0 <= self.min_distance <= self.max_distance):
            raise NavmemError(f"frontier config: need 0 <= min_distance <= max_distance (finite), got "
                              f"{self.min_distance}, {self.max_distance}")


def check_exploration_settings(config: object, steps: str, attempts: str) -> None:
    """NavmemError naming the first exploration setting of `config` under which no sample could be made.

    `steps` and `attempts` name the config's step-cap and attempt-budget fields (they differ between
    the frontier and lifelong configs); the other fields are shared.
    """
    name = type(config).__name__
    p_best, kinds = getattr(config, "p_best"), tuple(getattr(config, "goal_kinds"))
    if not (math.isfinite(p_best) and 0.0 <= p_best <= 1.0):
        raise NavmemError(f"{name}: p_best must lie in [0, 1], got {p_best}")
    if not kinds or any(k not in GOAL_KINDS for k in kinds):
        raise NavmemError(f"{name}: goal_kinds {kinds!r} must be a non-empty subset of {GOAL_KINDS}")
    budgets = (("decision_interval", "steps between decisions"), (steps, "the step cap: no step, no decision"),
               (attempts, "the attempt budget"))
    for field_name, what in budgets:
        value = getattr(config, field_name)
        if value < 1:
            raise NavmemError(f"{name}: {field_name} must be >= 1 ({what}), got {value}")
    views = getattr(config, "current_views", 0)
    if not 0 <= views <= 12:
        raise NavmemError(f"{name}: current_views must lie in 0..12 (4: the released code's 90-degree views), got {views}")
    cell = getattr(config, "map_cell")
    if not (math.isfinite(cell) and 0.0 < cell <= 1.0):
        raise NavmemError(f"{name}: map_cell must lie in (0, 1] metres, got {cell}")
    for field_name in ("size", "height"):
        size = getattr(config, field_name, 0)
        if not (8 <= size <= 4096 or (field_name == "height" and size == 0)):
            raise NavmemError(f"{name}: {field_name} must lie in 8..4096 pixels, got {size}")
