"""The hiermem recipes' frozen-tower features, computed once per frame and cached beside the frames.

Move-to-Anything freezes its SigLIP, so a frame's tower output is the same at every epoch: with a
pretrained tower (``policy.backbone``) left frozen and ``data.cache_features`` on, `feature_collate`
runs the policy's own `tower_features` once over every (episode, frame) the train and val datasets
serve, stores the results with `navmem.policies.feature_cache` under the data directory's
``features/`` (RUN/data/features, or ``<--data DIR>/features``), keyed by the tower's sha256, and
returns a collator whose batches carry ``vision_features`` from the cache instead of pixels. Training
then costs the projector, the memory and the language model only.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch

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


def feature_collate(policy: HierMemTrainConfig, reader: Any, datasets: Iterable[Any], root: Path,
                    progress: bool = True) -> Callable[[list[Any]], dict[str, Any]]:
    """The processor's collate with `vision_features` from the tower's cache under `root` (built first if needed)."""
    from navmem.policies.feature_cache import FeatureSpec, build_feature_cache

    episodes = served_frames(datasets)
    # the tower is the directory's frozen weights; building the whole tiny policy is cheap, and forking
    # the RNG leaves the training run's random stream as it would be without a cache
    with torch.random.fork_rng(devices=[]):
        trained = TrainableHierMem(policy).eval()
    model, processor = trained.policy, trained.processor
    first = np.asarray(reader.frames(episodes[0][0], episodes[0][1][:1]))

    def encode(frames: np.ndarray) -> torch.Tensor:
        return model.tower_features(processor.preprocess(list(frames))).float()

    with torch.inference_mode():
        shape = tuple(encode(first).shape[1:])
    spec = FeatureSpec(backbone_sha256=policy.backbone_sha256, encoder=encoder_name(model),
                       frame_size=(int(first.shape[1]), int(first.shape[2])), shape=shape)
    cache = build_feature_cache(root, spec, episodes, reader.frames, encode, progress=progress,
                                log=lambda m: print(m, file=sys.stderr, flush=True))
    return functools.partial(processor.collate, features=cache)


def encoder_name(model: Any) -> str:
    """What the cached features are: the hidden state LLaVA-OneVision selects, under the tower's normalisation."""
    cfg = model.llava.config
    c = model.config
    return (f"hiermem/siglip hidden_states[{cfg.vision_feature_layer}] {cfg.vision_feature_select_strategy}, "
            f"frames resized to {c.frame_size} px, mean {list(c.image_mean)} std {list(c.image_std)}")
