"""The hiermem recipes' frozen-tower features, computed once per frame and cached beside the frames.

Move-to-Anything freezes its SigLIP, so a frame's tower output is the same at every epoch: with a
pretrained tower (``policy.backbone``) left frozen and ``data.cache_features`` on, `feature_collate`
runs the policy's own `tower_features` once over every (episode, frame) the train and val datasets
serve, stores the results with `navmem.policies.feature_cache` beside the frames of the reader that
holds them, keyed by the tower's sha256 and the frame set: RUN/data/features (or
``<--data DIR>/features``), and each DAgger round's RUN/dagger/round-k/features, so a run never
writes into another run's data but its own frames. The collator's batches then carry
``vision_features`` from those caches (`FeatureCaches`) instead of pixels. Training then costs the
projector, the memory and the language model only.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from navmem.errors import NavmemError
from navmem.policies.hiermem.trainable import HierMemTrainConfig, TrainableHierMem


def caches_features(policy: HierMemTrainConfig, cache_features: bool) -> bool:
    """Whether a run of `policy` reads its tower's features from a cache: a pretrained tower, frozen."""
    return bool(cache_features and policy.backbone and not policy.tower_trains)


def served_frames(datasets: Iterable[Any]) -> list[tuple[str, list[int]]]:
    """(episode_id, frame indices) of every frame the `ImitationDataset`s' samples hold in memory."""
    frames: dict[str, set[int]] = {}
    for data in datasets:
        for row in data.rows:
            memory = row["memory"] if data.max_history is None else row["memory"][-data.max_history:]
            frames.setdefault(row["episode_id"], set()).update(int(f) for f in memory)
    return [(eid, sorted(ix)) for eid, ix in sorted(frames.items())]


def feature_collate(policy: HierMemTrainConfig, parts: Sequence[tuple[Path, Any]], datasets: Iterable[Any],
                    progress: bool = True) -> Callable[[list[Any]], dict[str, Any]]:
    """The processor's collate with `vision_features` from the tower's caches (built first where needed).

    `parts`: (data directory, its reader) of each reader the datasets' frames come from (one, or a dataset and
    its DAgger rounds, chained): the frames of each reader's episodes are cached under ``<directory>/features``.
    """
    from navmem.policies.feature_cache import FeatureSpec, build_feature_cache
    from navmem.policies.feature_caches import FeatureCaches

    episodes = served_frames(datasets)
    owned = [_episode_ids(reader) for _, reader in parts]
    stray = [e for e, _ in episodes if not any(e in ids for ids in owned)]
    if stray:
        raise NavmemError(f"feature cache: episode {stray[0]!r} is served but none of the readers holds it")
    # the tower is the directory's frozen weights; building the whole tiny policy is cheap, and forking
    # the RNG leaves the training run's random stream as it would be without a cache
    with torch.random.fork_rng(devices=[]):
        trained = TrainableHierMem(policy).eval()
    model, processor = trained.policy, trained.processor

    def encode(frames: np.ndarray) -> torch.Tensor:
        return model.tower_features(processor.preprocess(list(frames))).float()

    caches = []
    for (directory, reader), ids in zip(parts, owned):
        mine = [(e, frames) for e, frames in episodes if e in ids]
        if not mine:
            continue
        first = np.asarray(reader.frames(mine[0][0], mine[0][1][:1]))
        with torch.inference_mode():
            shape = tuple(encode(first).shape[1:])
        spec = FeatureSpec(backbone_sha256=policy.backbone_sha256, encoder=encoder_name(model),
                           frame_size=(int(first.shape[1]), int(first.shape[2])), shape=shape)
        caches.append(build_feature_cache(Path(directory) / "features", spec, mine, reader.frames, encode,
                                          progress=progress, log=lambda m: print(m, file=sys.stderr, flush=True)))
    return functools.partial(processor.collate, features=FeatureCaches(caches))


def _episode_ids(reader: Any) -> set[str]:
    """The ids of the episodes `reader` holds (its ``episodes``: a pyarrow table or a list of rows)."""
    table = reader.episodes
    if hasattr(table, "column"):
        return {str(e) for e in table.column("episode_id").to_pylist()}
    return {str(row["episode_id"]) for row in table}


def encoder_name(model: Any) -> str:
    """What the cached features are: the hidden state LLaVA-OneVision selects, under the tower's normalisation."""
    cfg = model.llava.config
    c = model.config
    return (f"hiermem/siglip hidden_states[{cfg.vision_feature_layer}] {cfg.vision_feature_select_strategy}, "
            f"frames resized to {c.frame_size} px, mean {list(c.image_mean)} std {list(c.image_std)}")
