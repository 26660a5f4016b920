"""What every episode sampler shares: one simulator walked over the scenes, closed at the end."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from navmem.episode import Episode
from navmem.sim.base import SimConfig, Simulator, SimulatorFactory


def scenes_with_simulator(scene_ids: Sequence[str], size: int,
                          sim_factory: SimulatorFactory | None = None) -> Iterator[tuple[str, Simulator]]:
    """Yield (scene id, simulator) for each scene; the simulator (default: the embedded one rendering
    `size` x `size` frames) is built once and closed when the loop ends, however it ends."""
    if sim_factory is None:
        from navmem.sim.embedded import embedded_factory

        sim_factory = embedded_factory(SimConfig(width=size, height=size))
    sim = sim_factory()
    try:
        for scene_id in scene_ids:
            yield scene_id, sim
    finally:
        sim.close()


@dataclass
class SceneReport:
    """How sampling went in one scene."""

    scene_id: str
    split: str
    requested: int
    found: int = 0
    attempts: int = 0
    rejected: dict[str, int] = field(default_factory=dict)  # reason -> count


@dataclass
class MoveToResult:
    """Episodes (with their frames, one per segment) and the per-house reports."""

    episodes: list[Episode]
    frames: dict[str, list[np.ndarray]]
    reports: list[SceneReport]
