"""The astra recipes' vision tower: the pretrained DINOv3 a run needs, and its features cached beside the frames.

AstraNav-Memory freezes a pretrained DINOv3; `astra-cpu` runs on the tower a vision run trains
(`DEFAULT_TOWER`, made by `MAKE_TOWER`), read from ``policy.backbone`` (`navmem.policies.astra.tower`).
A run whose tower is missing stops at once, saying how to make it or how to run on the random tiny
tower instead (``--set policy.backbone=``).

A frozen tower gives a frame the same features at every epoch, so with ``data.cache_features`` they
are computed once (`feature_caches`): for each dataset, over exactly the (episode, frame) pairs its
train and val decision samples show (memory frames are banked every ``bank_every`` steps, so far fewer
than the frames stored), into ``<dataset dir>/features/<key>-<frames>/`` (`navmem.policies.feature_cache`:
keyed by the tower's sha256 and the frame set, so runs of another ``data.memory`` or ``data.bank_every``
on one dataset each get theirs, or share a finished cache of more frames; resumable, checked). The
features are those of the frames as a sample serves them: the stored frame, resized to
``policy.frame_size`` as the dataset resizes it, through the tower. The samples then skip decoding
their frames, and the collator hands the navigator ``backbone_features``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError

DEFAULT_TOWER = "runs/vision-dinov3/backbone"  # relative to the working directory, as --out paths are
# the recipe's DINOv3 defaults: patch 16, trained at 208 x 176 (half these frames; it probes as well at 400 x 352)
MAKE_TOWER = "navmem train vision-cpu --out runs/vision-dinov3"


def run_tower(policy: Any) -> Path | None:
    """The tower directory a run's policy config names (None: the base's own); a missing one refused in one
    line that says how to make it, or how to run without it."""
    from navmem.policies.astra.tower import check_tower, tower_directory

    try:
        directory = tower_directory(policy.base, policy.backbone)
    except NavmemError:
        path = Path(policy.backbone)
        if path.exists():
            raise
        where = "" if path.is_absolute() else f" (relative to {Path.cwd()})"
        raise NavmemError(f"policy.backbone {policy.backbone}: no vision tower there{where}; make it with "
                          f"`{MAKE_TOWER}`, or run on the random tiny tower with --set policy.backbone=") from None
    if directory is not None:
        check_tower(directory, policy.base, policy.backbone_sha256)
    return directory


def caches_features(policy: Any, data: Any, tower: Path | None) -> bool:
    """Whether a run reads its tower's features from caches: a tower directory, frozen, and asked for."""
    return bool(data.cache_features) and tower is not None and not policy.train_backbone and policy.rate != 1


def feature_caches(tower: Path, policy: Any, datasets: Sequence[tuple[Path, Any, Sequence[Any]]]) -> Any:
    """`FeatureCaches` over one feature cache per dataset, built now where missing or unfinished.

    `datasets`: (dataset directory, its reader, the decision-sample datasets read from it), whose
    samples' frames are the ones cached.
    """
    from navmem.data.loaders.coordinate import stored_frame_size
    from navmem.policies.astra.tower import check_tower
    from navmem.policies.backbone import VisionBackbone
    from navmem.policies.feature_cache import FeatureSpec, build_feature_cache
    from navmem.policies.feature_caches import FeatureCaches

    info = check_tower(tower, policy.base, policy.backbone_sha256)
    backbone = VisionBackbone.from_pretrained(tower)
    height, width = policy.frame_size
    shape = (backbone.hidden_size, *backbone.grid_size(height, width))
    caches = []
    for directory, reader, samples in datasets:
        try:
            stored = stored_frame_size(reader)
        except NavmemError as exc:
            raise NavmemError(f"{directory}: {exc}; set data.cache_features=false to read its frames") from None
        spec = FeatureSpec(backbone_sha256=info["sha256"], encoder=f"astra/{info['model_type']} patch grid at "
                           f"{height}x{width}", frame_size=stored, shape=shape)
        episodes: dict[str, set[int]] = {}
        for part in samples:
            for i in range(len(part)):
                for episode, frame in part.frame_keys(i):
                    episodes.setdefault(episode, set()).add(frame)
        caches.append(build_feature_cache(Path(directory) / "features", spec, sorted(episodes.items()), reader.frames,
                                          frame_encoder(backbone, policy.frame_size), progress=False,
                                          log=lambda m: print(m, file=sys.stderr, flush=True)))
    return FeatureCaches(caches)


def frame_encoder(backbone: Any, frame_size: tuple[int, int]) -> Any:
    """Stored uint8 frames (n, H, W, 3) → the tower's patch grids (n, C, Hp, Wp) of them at `frame_size`, the
    frames resized as `CoordinateDataset` resizes them (what the navigator's own forward would see)."""
    from navmem.data.loaders.samples import resize_frames
    from navmem.policies.backbone import frames_to_tensor

    def encode(rgb: Any) -> Any:
        return backbone(resize_frames(frames_to_tensor(rgb), frame_size))

    return encode
