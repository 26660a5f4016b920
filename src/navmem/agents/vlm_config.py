"""The compressed-memory agent's settings (`VLMAgentConfig`) and their `--set key=value` parsing.

Kept apart from the agent (`navmem.agents.vlm`) so that the agent module holds the behaviour only;
`VLM_OPTIONS` lists every option `navmem eval --agent astra --set ...` accepts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum

from navmem.config import parse_settings, replace_fields, settings_of
from navmem.errors import NavmemError
from navmem.sim.occupancy import MapConfig


class AnswerMode(str, Enum):
    """How a decision's answer is read from the model."""

    FREE = "free"  # greedy generation, parsed (AstraNav-Memory's)
    CHOICE = "choice"  # greedy for the kind; a frontier answer is the listed candidate the model scores highest


class Planner(str, Enum):
    """The local planner that walks to a named point."""

    AUTO = "auto"  # the simulator's follower when it has one, else the agent's map
    FOLLOWER = "follower"
    MAP = "map"


@dataclass(frozen=True)
class VLMAgentConfig:
    """Tunables of the compressed-memory agent."""

    decide_every: int = 8  # K: steps between decisions while a sub-goal is being followed
    max_frames: int | None = 500  # memory cap (AstraNav-Memory's longest memory)
    evict_chunk: int | None = None  # frames dropped at once when the cap is hit (default max_frames // 4)
    max_new_tokens: int = 32  # answer length cap ("The next frontier is at <coordinate>-12.25, 3.50</coordinate>.")
    reach_radius: float = 0.5  # a sub-goal point counts as reached this close (m)
    stop_margin: float = 0.25  # STOP this far inside the goal radius of a named target (m), as a safety margin
    snap_distance: float = 1.5  # how far a named point may be from navigable floor (m)
    lookahead: float = 0.6  # map planner: metres along the path to the steering waypoint
    heading_tolerance_deg: float = 9.0  # map planner: move forward within this angle of the waypoint
    planner: Planner = Planner.AUTO
    answer_mode: AnswerMode = AnswerMode.FREE
    instruction_in_prefix: bool = True  # AstraNav-Memory's layout; False puts it in the question suffix
    # the decision sample's settings, as the checkpoint was trained (`data.loaders.coordinate` module doc):
    bank_every: int = 1  # memory keeps every k-th step's frame (and each decision's current one)
    max_frontiers: int = 0  # candidate frontiers of the agent's own map listed in the question (0: none)
    min_frontier_distance: float = 0.75  # frontiers nearer than this are not offered (as in the data)
    current_views: int = 0  # at each decision turn in place, keeping this many views all around (released code: 4)
    clear_memory_per_subgoal: bool = False  # the ablation "memory cleared at every sub-task" (lifelong)
    # a target answer stands only when the model gives the target kind at least this probability against
    # the frontier kind (teacher-forced, `kind_prefix_ids`); below it the decision is a frontier one.
    # 0: off, the greedy kind stands (AstraNav-Memory's reading). Pick it on held-out samples
    # (`navmem calibrate target`), never on the evaluation episodes.
    target_threshold: float = 0.0
    map: MapConfig = field(default_factory=MapConfig)

    def __post_init__(self) -> None:
        """Check every setting now, naming the bad value (and the valid ones for the planner)."""
        for name, kind in (("planner", Planner), ("answer_mode", AnswerMode)):
            try:
                object.__setattr__(self, name, kind(getattr(self, name)))
            except ValueError:
                valid = ", ".join(repr(p.value) for p in kind)
                raise NavmemError(f"{name} {getattr(self, name)!r} is not one of {valid}") from None
        for name in ("decide_every", "max_new_tokens", "bank_every"):
            if getattr(self, name) < 1:
                raise NavmemError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.max_frames is not None and self.max_frames < 1:
            raise NavmemError(f"max_frames must be >= 1 or none, got {self.max_frames}")
        if self.evict_chunk is not None and not 1 <= self.evict_chunk <= (self.max_frames or self.evict_chunk):
            raise NavmemError(f"evict_chunk must be in [1, max_frames={self.max_frames}], got {self.evict_chunk}")
        for name in ("reach_radius", "snap_distance", "lookahead", "heading_tolerance_deg", "min_frontier_distance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise NavmemError(f"{name} must be a finite number > 0, got {value}")
        if self.max_frontiers < 0:
            raise NavmemError(f"max_frontiers must be >= 0, got {self.max_frontiers}")
        if not 0 <= self.current_views <= 12:
            raise NavmemError(f"current_views must lie in 0..12 (4: the released code's), got {self.current_views}")
        if not (math.isfinite(self.target_threshold) and 0.0 <= self.target_threshold < 1.0):
            raise NavmemError(f"target_threshold must lie in [0, 1), got {self.target_threshold}")
        if not (math.isfinite(self.stop_margin) and self.stop_margin >= 0):
            raise NavmemError(f"stop_margin must be a finite number >= 0, got {self.stop_margin}")


# Every VLMAgentConfig field but the map's geometry is an option (read by `navmem.config`, the one
# settings parser), plus the tiny navigator's compression rate (a checkpoint carries its own).
VLM_OPTIONS: tuple[str, ...] = (*(k for k in settings_of(VLMAgentConfig) if "." not in k), "rate")


def parse_vlm_options(options: Mapping[str, str], checkpoint: str | None = None,
                      agent: str = "astra") -> tuple[VLMAgentConfig, int | None]:  # fmt: skip
    """String options → (agent config, tiny navigator rate or None); NavmemError naming the bad key or
    value (and `agent`, the name the agent was asked for by)."""
    where = f"agent {agent!r}: "
    fields = {k: v for k, v in settings_of(VLMAgentConfig).items() if "." not in k}
    values = parse_settings({**fields, "rate": int}, options, where=where)
    rate = values.pop("rate", None)
    if rate is not None:
        if checkpoint is not None:
            raise NavmemError(f"{where}--set rate={options['rate']}: 'rate' is for the tiny navigator; "
                              "a checkpoint carries its own")
        from navmem.policies.astra.configuration import check_rate

        rate = check_rate(rate)
    return replace_fields(VLMAgentConfig(), values, where), rate
