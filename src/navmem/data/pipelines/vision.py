"""The ``vision`` pipeline: labelled frames of houses for pretraining and probing vision towers.

``navmem generate vision --houses 0:400 --sizes 48,400x352 --views-per-house 64 --out DIR`` renders,
per house, `views_per_house` views from uniform navigable poses (`vision_frames.render_views`) at
every size of `sizes`, the same poses at each size. A house outside `split` yields an empty shard
counted as rejected ("val_unseen house" by default), so no frame of a held-out house enters a
pretraining set unless ``--split val_unseen`` (or ``all``) asks for the probe sets.

Each (house, size) is one episode, ``house_00003/vision/48x48``: its steps are the views (pose,
frame_index), its frames the RGB renders, its labels (``labels.parquet``,
`navmem.data.store.labels`) the category maps (indices into `vision_frames.CATEGORY_NAMES`, which
the episode's info_json lists) and the depth in millimetres. One sample per frame (answer_kind
"view", memory_frames [i]) carries the frame's size and the categories covering >= 1 % of it in
extra_json, so HF ``datasets`` users get an index of frames, and the closing summary's samples/min
is frames/min. `navmem.data.loaders.vision` serves batches of one size.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

import numpy as np

from navmem.data.pipelines.vision_frames import CATEGORY_NAMES, MAX_VIEWS, check_size, render_views
from navmem.data.store.shard import Shard
from navmem.errors import NavmemError
from navmem.scene.house import seed_from_scene_id
from navmem.scene.splits import SPLITS, split_of
from navmem.sim.base import SimConfig, Simulator

PIPELINE = "vision"
IN_VIEW_FRACTION = 0.01  # a category counts as in view when it covers this share of the frame
MAX_SIZES = 8


def parse_sizes(text: str) -> list[tuple[int, int]]:
    """'48,96' or '48,400x352' (HxW) -> [(48, 48), (400, 352)]; NavmemError naming `sizes` otherwise."""
    if not isinstance(text, str) or not text.strip():
        raise NavmemError(f"sizes {text!r}: expected sizes in pixels separated by commas, e.g. 48,96 or 48,400x352")
    sizes: list[tuple[int, int]] = []
    for part in text.split(","):
        dims = part.strip().lower().split("x")
        try:
            values = [int(d) for d in dims]
        except ValueError:
            raise NavmemError(f"sizes {text!r}: {part.strip()!r} is not a size (N for NxN, or HxW)") from None
        if len(values) not in (1, 2):
            raise NavmemError(f"sizes {text!r}: {part.strip()!r} is not a size (N for NxN, or HxW)")
        size = check_size((values[0], values[-1]), f"sizes {text!r}: size")
        if size in sizes:
            raise NavmemError(f"sizes {text!r}: {size[0]}x{size[1]} is given twice")
        sizes.append(size)
    if len(sizes) > MAX_SIZES:
        raise NavmemError(f"sizes {text!r}: at most {MAX_SIZES} sizes in one dataset")
    return sizes


@dataclass(frozen=True)
class VisionConfig:
    """Settings of the vision pipeline (recorded in the dataset's meta/generation.json)."""

    seed: int = 0
    sizes: str = field(default="96", metadata={"help": "frame sizes, N (square) or HxW, comma-separated, "
                                                       "e.g. 48,400x352"})
    views_per_house: int = field(default=64, metadata={"range": (1, MAX_VIEWS), "help": "views per house"})
    split: str = field(default="train", metadata={"help": "houses rendered: train, val_unseen (probe sets) "
                                                          "or all; the others are refused"})

    def __post_init__(self) -> None:
        """Refuse bad settings by name before any house is rendered."""
        parse_sizes(self.sizes)
        if self.split not in SPLITS + ("all",):
            raise NavmemError(f"split {self.split!r}: choose one of train, val_unseen, all")
        if isinstance(self.views_per_house, bool) or not isinstance(self.views_per_house, int) \
                or not 1 <= self.views_per_house <= MAX_VIEWS:
            raise NavmemError(f"views_per_house must be an int in 1..{MAX_VIEWS}, got {self.views_per_house!r}")

    def frame_sizes(self) -> list[tuple[int, int]]:
        """The (H, W) sizes, in the order given."""
        return parse_sizes(self.sizes)

    def sim_config(self) -> SimConfig:
        """The workers' simulator renders the first size; the others get simulators of their own per house."""
        h, w = self.frame_sizes()[0]
        return SimConfig(width=w, height=h)


def episode_id(scene_id: str, size: tuple[int, int]) -> str:
    """The episode holding one house's views at one size."""
    return f"{scene_id}/{PIPELINE}/{size[0]}x{size[1]}"


def in_view(category: np.ndarray) -> list[str]:
    """The categories (not "<none>") covering at least IN_VIEW_FRACTION of a category map, by index."""
    counts = np.bincount(category.ravel(), minlength=len(CATEGORY_NAMES))
    keep = np.flatnonzero(counts >= IN_VIEW_FRACTION * category.size)
    return [CATEGORY_NAMES[i] for i in keep if i > 0]


def _simulator_for(sim: Simulator, size: tuple[int, int]) -> tuple[Simulator, bool]:
    """`sim` when it renders `size`, else a new embedded simulator of the loaded house at `size` (to close)."""
    config = getattr(sim, "config", None)
    if isinstance(config, SimConfig) and (config.height, config.width) == size:
        return sim, False
    from navmem.sim.embedded import EmbeddedSimulator

    base = config if isinstance(config, SimConfig) else SimConfig()
    house = getattr(sim, "house", None)  # the house already built: no second generation
    return EmbeddedSimulator(dataclasses.replace(base, width=size[1], height=size[0]), house=house), True


def generate_shard(scene_id: str, config: VisionConfig, sim: Simulator) -> Shard:
    """One house's labelled views at every configured size (see the module doc)."""
    shard = Shard(scene_id)
    split = split_of(scene_id)
    if config.split != "all" and split != config.split:
        shard.rejected[f"{split} house"] += 1
        return shard
    house_seed = seed_from_scene_id(scene_id)
    sim.load_scene(scene_id)
    for size in config.frame_sizes():
        render_sim, own = _simulator_for(sim, size)
        try:
            views = render_views(house_seed, config.views_per_house, size, config.seed, sim=render_sim)
        finally:
            if own:
                render_sim.close()
        eid = episode_id(scene_id, size)
        shard.episodes.append({
            "episode_id": eid, "scene_id": scene_id, "split": split, "pipeline": PIPELINE, "instruction": "",
            "num_steps": len(views),
            "info_json": json.dumps({"height": size[0], "width": size[1], "seed": config.seed,
                                     "category_names": list(CATEGORY_NAMES)}, sort_keys=True),
        })
        for i, view in enumerate(views):
            x, y, z = view.position
            shard.steps.append({"episode_id": eid, "step_index": i, "x": x, "y": y, "z": z,
                                "heading": view.heading, "action": -1, "frame_index": i})
            shard.samples.append({
                "sample_id": f"{eid}/{i}", "episode_id": eid, "pipeline": PIPELINE, "instruction": "",
                "goal_kind": "", "goal_category": "", "answer": "", "answer_kind": "view", "answer_x": None,
                "answer_y": None, "memory_frames": [i], "target_action": -1, "goal_image_frame": -1,
                "extra_json": json.dumps({"height": size[0], "width": size[1], "in_view": in_view(view.category)},
                                         sort_keys=True),
            })
        shard.frames[eid] = np.stack([v.rgb for v in views])
        shard.labels[eid] = (np.stack([v.category for v in views]), np.stack([v.depth for v in views]))
    return shard
