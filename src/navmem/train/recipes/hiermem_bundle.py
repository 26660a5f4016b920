"""The hiermem recipes' data bundle: the readers of a run's data (generated, another run's, a `bc` dataset,
DAgger rounds), its episode chunks, and the collator (with the frozen tower's cached features when the
policy has one). `hiermem-cpu`, the GPU recipes and `navmem calibrate stop` build their data with it."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from navmem.data.pipelines.house_cache import generate_cache, is_cache
from navmem.errors import NavmemError
from navmem.policies.hiermem.trainable import HierMemTrainConfig, make_processor, resolve_config
from navmem.train.chunks import FlattenChunks
from navmem.train.recipe import DataBundle, open_data_dir
from navmem.train.recipes.hiermem_data import HierMemDataConfig, episode_chunks
from navmem.train.recipes.hiermem_features import caches_features, feature_collate


def build_data(data: HierMemDataConfig, policy: HierMemTrainConfig, data_dir: Path | None,
               cache_dir: Path) -> DataBundle:
    """Chunks of the train split's samples to train on, of val_unseen for the held-out loss."""
    from navmem.data.loaders.imitation import ImitationDataset
    from navmem.data.pipelines.house_cache import CachedReader

    reader: Any
    policy = resolve_config(policy)  # the tower's size and sha256 (the loop has resolved it already)
    processor = make_processor(policy)
    if data_dir is not None and is_cache(Path(data_dir)):
        # another hiermem run's RUN/data
        reader, source = CachedReader(Path(data_dir), policy.image_size), str(data_dir)
    elif data_dir is not None:
        reader = open_data_dir(Path(data_dir))
        source = str(data_dir)
    else:
        root = generate_cache(data, policy.image_size, Path(cache_dir),
                              log=lambda m: print(m, file=sys.stderr, flush=True))
        reader, source = CachedReader(root), str(root)
    readers: list[Any] = [reader]
    sources: tuple[str, ...] = (source,)
    if data.dagger_checkpoint:
        from navmem.data.loaders.imitation import ChainedReader

        readers, sources = _with_dagger(reader, source, data, policy.image_size, Path(cache_dir).parent)
        reader = ChainedReader(readers)
    kw: dict[str, Any] = {"inflection_weight": data.inflection_weight, "max_history": data.max_history or None,
                          "sources": None if data.sources == "all" else [data.sources]}
    try:
        train = ImitationDataset(reader, splits=["train"], **kw)
    except NavmemError as exc:
        raise NavmemError(f"{source}: {exc}") from None
    if not data.serve_noisy:
        _drop_noisy(train)
    try:
        val = ImitationDataset(reader, splits=["val_unseen"], **kw)
    except NavmemError:
        val = None  # no val_unseen house in the range: no held-out loss
    chunks = episode_chunks(train, data.chunk)
    if data.dagger_checkpoint:
        from navmem.data.pipelines.dagger import is_dagger_rollout, repeat_for_share

        flags = [is_dagger_rollout(train.rows[c[0]]["episode_id"]) for c in chunks.items]
        chunks.items = repeat_for_share(chunks.items, flags, data.dagger_share)
    collate: Any = processor.collate
    if caches_features(policy, data.cache_features):
        # a frozen pretrained tower: its features once per frame, beside each reader's frames (hiermem_features)
        collate = feature_collate(policy, [(Path(s), r) for s, r in zip(sources, readers)],
                                  [d for d in (train, val) if d is not None], progress=sys.stderr.isatty())
    return DataBundle(train=chunks, collate=FlattenChunks(collate),
                      val=episode_chunks(val, data.chunk) if val is not None else None, source=" + ".join(sources),
                      sources=sources)


def _with_dagger(reader: Any, source: str, data: HierMemDataConfig, image_size: int,
                 run_dir: Path) -> tuple[list[Any], tuple[str, ...]]:
    """`reader` and a reader of every DAgger round of ``data.dagger_checkpoint`` (generated under `run_dir` if
    needed), with their directories."""
    from navmem.data.pipelines.dagger import dagger_checkpoints, dagger_root, generate_dagger_cache
    from navmem.data.pipelines.house_cache import CachedReader

    readers, sources = [reader], [source]
    for k, checkpoint in enumerate(dagger_checkpoints(data), start=1):
        root = generate_dagger_cache(data, image_size, dagger_root(run_dir, k), checkpoint=checkpoint, round_index=k,
                                     log=lambda m: print(m, file=sys.stderr, flush=True))
        readers.append(CachedReader(root, image_size))
        sources.append(str(root))
    return readers, tuple(sources)


def _drop_noisy(samples: Any) -> None:
    """Keep only the follower's own rollouts (perturbed ones have ids ending ``_n<k>`` or ``_p<k>``)."""
    import re

    samples.rows = [r for r in samples.rows if not re.search(r"_[np]\d+$", r["episode_id"])]
    if not samples.rows:
        raise NavmemError("data.serve_noisy=false leaves no training sample")
