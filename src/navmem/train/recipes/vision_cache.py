"""The vision recipe's frames: labelled views rendered once into a run's data directory, read memory-mapped.

Layout (one directory, complete when meta/info.json exists: it is written last)::

    meta/info.json            {"format": "navmem-vision-frames", "config": what was rendered, "counts": per split}
    <split>/rgb.npy           (N, S, S, 3) uint8
    <split>/category.npy      (N, S, S) uint8, indices into vision_frames.CATEGORY_NAMES
    <split>/depth.npy         (N, S, S) float16 metres (half precision: 4e-4 relative, far below what is learnt)
    <split>/scenes.json       the scene id of every view, in order

Views come from `navmem.data.pipelines.vision_frames.render_views` (deterministic in house, count,
size and seed), so the same config renders the same bytes, and meta/info.json (which the training
loop fingerprints) holds no timestamp. A directory of another config is rendered again, not reused.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from navmem.errors import NavmemError
from navmem.files import atomic_target, atomic_write_json

FORMAT = "navmem-vision-frames"
INFO = Path("meta") / "info.json"
ARRAYS = ("rgb", "category", "depth")


def _save_npy(path: Path, array: np.ndarray) -> None:
    with atomic_target(path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, array, allow_pickle=False)


def generated_frames(houses: str, per_house: int, val_per_house: int, size: int, seed: int, root: Path) -> Path:
    """The views of `houses` at `size` px under `root`: rendered now unless `root` already holds them."""
    from navmem.data.pipelines.vision_frames import render_views
    from navmem.scene.splits import parse_house_range, split_of
    from navmem.sim.base import SimConfig
    from navmem.sim.embedded import EmbeddedSimulator

    config = {"houses": houses, "frames_per_house": per_house, "val_frames_per_house": val_per_house,
              "size": size, "seed": seed}
    info = _read_info(root)
    if info is not None and info.get("config") == config:
        return root
    counts = {}
    sim = EmbeddedSimulator(SimConfig(width=size, height=size))
    try:
        for split, count in (("train", per_house), ("val_unseen", val_per_house)):
            seeds = [h for h in parse_house_range(houses) if split_of(h) == split]
            views = [v for h in seeds for v in render_views(h, count, (size, size), seed, sim=sim)] if count else []
            arrays = {"rgb": np.zeros((0, size, size, 3), np.uint8), "category": np.zeros((0, size, size), np.uint8),
                      "depth": np.zeros((0, size, size), np.float16)}
            if views:
                arrays = {"rgb": np.stack([v.rgb for v in views]), "category": np.stack([v.category for v in views]),
                          "depth": np.stack([v.depth for v in views]).astype(np.float16)}
            for name, array in arrays.items():
                _save_npy(root / split / f"{name}.npy", array)
            atomic_write_json(root / split / "scenes.json", [v.scene_id for v in views])
            counts[split] = len(views)
    finally:
        sim.close()
    atomic_write_json(root / INFO, {"format": FORMAT, "config": config, "counts": counts})
    return root


def _read_info(root: Path) -> dict[str, Any] | None:
    try:
        info = json.loads((Path(root) / INFO).read_text())
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) and info.get("format") == FORMAT else None


def open_frames(root: Path, size: int) -> dict[str, FrameSet]:
    """The views of each split under `root`; NavmemError for a directory that holds none, or another size."""
    root = Path(root)
    info = _read_info(root)
    if info is None:
        raise NavmemError(f"--data {root}: not a vision frames directory (no complete {INFO}; "
                          "a vision-cpu run's RUN/data is one)")
    if info["config"].get("size") != size:
        raise NavmemError(f"--data {root}: views of {info['config'].get('size')} px, the tower trains on {size} "
                          "(policy.image_size)")
    return {split: FrameSet(root / split) for split, n in info.get("counts", {}).items() if n}


class FrameSet(Dataset):
    """The views of one split, memory-mapped: item i is {"rgb", "category", "depth"} numpy arrays."""

    def __init__(self, directory: Path) -> None:
        """Open the three arrays of `directory` (shapes checked against each other)."""
        try:
            self.arrays = {name: np.load(directory / f"{name}.npy", mmap_mode="r") for name in ARRAYS}
        except (OSError, ValueError) as exc:
            raise NavmemError(f"{directory}: unreadable vision frames ({exc})") from None
        n = {len(a) for a in self.arrays.values()}
        if len(n) != 1:
            raise NavmemError(f"{directory}: rgb, category and depth hold different numbers of views")

    def __len__(self) -> int:
        return len(self.arrays["rgb"])

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        return {name: np.asarray(a[i]) for name, a in self.arrays.items()}


def collate_frames(items: list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    """A batch: frames (B, 3, S, S) float in [0, 1], category (B, S, S) int64, depth (B, S, S) float32."""
    rgb = torch.from_numpy(np.stack([x["rgb"] for x in items]))
    return {"frames": rgb.permute(0, 3, 1, 2).float() / 255.0,
            "category": torch.from_numpy(np.stack([x["category"] for x in items]).astype(np.int64)),
            "depth": torch.from_numpy(np.stack([x["depth"] for x in items]).astype(np.float32))}
