"""The data pipelines, and the one table of those `navmem generate` runs.

A pipeline that `navmem generate NAME` runs makes one `Shard` per scene with
``generate_shard(scene_id, config, sim)``, its config a dataclass; `navmem.data.generation` writes the
shards into a dataset store, resumably, on local workers or Ray. `PIPELINES` maps each such name to a
builder that imports its module only when called, so listing the names (the CLI's sub-commands)
loads no pipeline:

- ``vlmb``: VLMB Stages 1-3 (Move-to-Anything): move-to segments (`moveto`), enriched (`enrich`),
  cross-validated (`validate`) and composed into multi-step instructions (`compose`);
- ``frontier``: OVON-style frontier sub-goal decisions of an exploring agent (AstraNav-Memory);
- ``lifelong``: GOAT-style runs of sub-tasks in one house without reset (AstraNav-Memory);
- ``bc``: the follower's rollouts of vlmb episodes as behaviour-cloning samples (`bc`, on the
  rollouts, labels and inflection weights of `imitation`);
- ``vision``: labelled views of houses (RGB, category map, depth) at several sizes, for pretraining
  and probing vision towers (`vision`, on `vision_frames.render_views`).

The other modules are stages of those, or pipelines that write elsewhere: `primitives` and
`primitive_stats` (the navigation primitives of R2R/RxR instructions, `navmem primitives`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from navmem.data.store.shard import Shard
from navmem.errors import NavmemError
from navmem.sim.base import Simulator


@dataclass(frozen=True)
class PipelineSpec:
    """A pipeline: its name, its shard function ``shard(scene_id, config, sim)`` and its config type.

    `recorded_as` is the name a dataset's meta/generation.json and meta/info.json give the config
    type ("" for its module path). The built-in pipelines keep the names their datasets have always
    recorded, so that moving a config class between modules changes no byte of a new dataset and
    never turns a finished one into "a different generation job" when it is resumed.
    """

    name: str
    shard: Callable[[str, Any, Simulator], Shard]
    config_class: type
    recorded_as: str = ""

    @property
    def config_name(self) -> str:
        """The config type's name as the dataset records it."""
        return self.recorded_as or f"{self.config_class.__module__}.{self.config_class.__qualname__}"


def _vlmb() -> PipelineSpec:
    from navmem.data.pipelines.vlmb import VlmbConfig, generate_shard

    return PipelineSpec("vlmb", generate_shard, VlmbConfig, "navmem.data.vlmb.VlmbConfig")


def _frontier() -> PipelineSpec:
    from navmem.data.pipelines.frontier import generate_shard
    from navmem.data.pipelines.frontier_config import FrontierConfig

    return PipelineSpec("frontier", generate_shard, FrontierConfig, "navmem.data.frontier.FrontierConfig")


def _lifelong() -> PipelineSpec:
    from navmem.data.pipelines.lifelong import LifelongConfig, generate_shard

    return PipelineSpec("lifelong", generate_shard, LifelongConfig, "navmem.data.lifelong.LifelongConfig")


def _bc() -> PipelineSpec:
    from navmem.data.pipelines.bc import BcConfig, generate_shard

    return PipelineSpec("bc", generate_shard, BcConfig, "navmem.data.imitation.BcConfig")


def _vision() -> PipelineSpec:
    from navmem.data.pipelines.vision import VisionConfig, generate_shard

    return PipelineSpec("vision", generate_shard, VisionConfig, "navmem.data.pipelines.vision.VisionConfig")


# pipeline name -> builder, which imports the pipeline's module when called
PIPELINES: dict[str, Callable[[], PipelineSpec]] = {"vlmb": _vlmb, "frontier": _frontier, "lifelong": _lifelong, "bc": _bc,
                                                  "vision": _vision}


def resolve_pipeline(name: str) -> PipelineSpec:
    """The pipeline called `name`, imported now; NavmemError for an unknown or missing one."""
    if name not in PIPELINES:
        raise NavmemError(f"unknown pipeline {name!r}; choose one of: {', '.join(PIPELINES)}")
    return PIPELINES[name]()
