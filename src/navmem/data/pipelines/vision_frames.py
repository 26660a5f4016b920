"""Labelled views of a house: RGB, a per-pixel category map and depth, from random navigable poses.

The unit the vision towers are pretrained and probed on. `render_views(house_seed, count, size,
seed)` places the embedded simulator's camera at `count` uniform navigable points of the house
with uniform headings and keeps, per view, the rendered RGB, the depth (metres along the optical
axis) and the semantic instance ids mapped to indices of the fixed vocabulary `CATEGORY_NAMES`.

The vocabulary is fixed (not per house) so that a category index means the same thing in every
frame, dataset and probe: index 0 is "<none>" (the ray hit nothing), then the structural classes
"wall", "door", "floor", "ceiling" (a doorframe counts as "door": it is the opening's visible
edge), then every furniture category of `navmem.scene.categories.CATEGORIES`, sorted by name.

The poses are drawn from ``default_rng([seed, house_seed])`` before any frame is rendered and do
not depend on `size`, so the same (house, count, seed) gives the same poses at every resolution:
a dataset holding several sizes shows each view at each of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navmem.errors import NavmemError
from navmem.scene.categories import CATEGORIES
from navmem.scene.house import House, scene_id_for_seed
from navmem.sim.base import AgentState, SimConfig, Simulator

STRUCTURAL_NAMES = ("wall", "door", "floor", "ceiling")
CATEGORY_NAMES: tuple[str, ...] = ("<none>", *STRUCTURAL_NAMES, *sorted(CATEGORIES))
CATEGORY_INDEX: dict[str, int] = {name: i for i, name in enumerate(CATEGORY_NAMES)}
ALIASES = {"doorframe": "door"}  # scene-graph categories labelled as another class (see module doc)
MIN_SIZE, MAX_SIZE = 8, 2048  # pixels per side a view may have
MAX_VIEWS = 100_000  # views one call may render: a larger count is a typo, refused before any work
assert len(CATEGORY_NAMES) < 256  # the category map is stored as an 8-bit image


@dataclass(frozen=True)
class LabelledView:
    """One rendered view with its dense labels; `heading` in radians (see `navmem.sim.base`)."""

    scene_id: str
    position: tuple[float, float, float]
    heading: float
    rgb: np.ndarray  # (H, W, 3) uint8
    category: np.ndarray  # (H, W) uint8, index into CATEGORY_NAMES
    depth: np.ndarray  # (H, W) float32 metres


def category_index(name: str) -> int:
    """The index of a scene-graph category in `CATEGORY_NAMES`; NavmemError for one outside the vocabulary."""
    name = ALIASES.get(name, name)
    try:
        return CATEGORY_INDEX[name]
    except KeyError:
        raise NavmemError(f"object category {name!r} is not in the vision vocabulary (CATEGORY_NAMES)") from None


def check_size(size: object, what: str = "size") -> tuple[int, int]:
    """`size` as (H, W) ints in [MIN_SIZE, MAX_SIZE]; NavmemError naming `what` otherwise."""
    if (not isinstance(size, (tuple, list)) or len(size) != 2
            or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in size)):
        raise NavmemError(f"{what} must be (height, width) in pixels, got {size!r}")
    h, w = int(size[0]), int(size[1])
    if not (MIN_SIZE <= h <= MAX_SIZE and MIN_SIZE <= w <= MAX_SIZE):
        raise NavmemError(f"{what} {h}x{w}: each side must lie in {MIN_SIZE}..{MAX_SIZE} pixels")
    return h, w


def category_lut(house: House) -> np.ndarray:
    """Instance id + 1 -> category index (entry 0 is the "nothing hit" id -1)."""
    top = max((o.instance_id for o in house.objects), default=0)
    lut = np.zeros(top + 2, np.uint8)
    for obj in house.objects:
        lut[obj.instance_id + 1] = category_index(obj.category)
    return lut


def sample_poses(sim: Simulator, house_seed: int, count: int, seed: int) -> list[AgentState]:
    """`count` uniform navigable positions with uniform headings, from ``default_rng([seed, house_seed])``."""
    rng = np.random.default_rng([int(seed), int(house_seed)])
    poses = []
    for _ in range(count):
        x, y, z = sim.sample_navigable(rng)
        poses.append(AgentState((float(x), float(y), float(z)), float(rng.uniform(0.0, 2.0 * math.pi))))
    return poses


def render_views(house_seed: int, count: int, size: tuple[int, int], seed: int,
                 sim: Simulator | None = None) -> list[LabelledView]:
    """`count` views of house `house_seed` from random navigable poses, random headings, at size (H, W);
    deterministic in (house_seed, count, size, seed).

    `sim`, when given, is an embedded simulator whose SimConfig renders (H, W) frames (workers reuse
    theirs); otherwise one is built for the call and closed after it.
    """
    h, w = check_size(size)
    if isinstance(house_seed, bool) or not isinstance(house_seed, (int, np.integer)) or house_seed < 0:
        raise NavmemError(f"house_seed must be a non-negative int, got {house_seed!r}")
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or not 0 <= count <= MAX_VIEWS:
        raise NavmemError(f"count must be an int in 0..{MAX_VIEWS}, got {count!r}")
    own = sim is None
    if own:
        from navmem.sim.embedded import EmbeddedSimulator

        sim = EmbeddedSimulator(SimConfig(width=w, height=h))
    else:
        config = getattr(sim, "config", None)
        if not isinstance(config, SimConfig) or (config.height, config.width) != (h, w):
            got = f"{config.height}x{config.width}" if isinstance(config, SimConfig) else "an unknown size"
            raise NavmemError(f"size {h}x{w}: the simulator given renders {got}")
    scene = scene_id_for_seed(int(house_seed))
    try:
        house = sim.load_scene(scene)
        if not isinstance(house, House):
            house = sim.house  # type: ignore[attr-defined]
        lut = category_lut(house)
        views = []
        for pose in sample_poses(sim, int(house_seed), int(count), seed):
            obs = sim.set_state(pose, check=False)  # type: ignore[call-arg]
            ids = np.asarray(obs.semantic)
            if ids.shape != (h, w):
                raise NavmemError(f"size {h}x{w}: the simulator rendered {ids.shape[0]}x{ids.shape[1]}")
            ids = ids.astype(np.int64) + 1
            ids[(ids < 0) | (ids >= len(lut))] = 0  # an id outside the table is no object: "<none>"
            views.append(LabelledView(
                scene_id=scene, position=pose.position, heading=pose.heading,
                rgb=np.ascontiguousarray(obs.rgb, dtype=np.uint8),
                category=lut[ids], depth=np.ascontiguousarray(obs.depth, dtype=np.float32)))
        return views
    finally:
        if own:
            sim.close()
