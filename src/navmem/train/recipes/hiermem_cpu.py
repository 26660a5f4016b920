"""`hiermem-cpu`: the hierarchical-memory policy on tiny random LLaVA-OneVision configs, trained on 2 CPU cores.

No weights can be downloaded here, so the whole model starts at random and trains, the SigLIP tower
included (Move-to-Anything freezes a pretrained one). Frames are small (``policy.image_size``, 48 px by
default), the memory short (W = ``policy.window``, M = ``policy.long_term`` slots). On a shared
machine run it with ``OMP_NUM_THREADS=1``: two intra-op threads on two busy cores made a step 20x
slower (docs/hiermem_runs.md, run 1).

Data (`navmem.train.recipes.hiermem_data`): behaviour cloning from the shortest-path follower on the
VLMB move-to episodes of the train houses of ``data.houses``, R-Nav and VLMB instructions, plus
rollouts with random moves and with forward pushes mixed in, labelled by the follower; cached under
RUN/data. The policy trains two auxiliary heads beside its actions (where the goal is in the frame,
and each visual token's semantic class), from the simulator's instance masks. ``--data DIR`` takes
another hiermem run's RUN/data (runs of one data config share it), or a finished `bc` dataset made
by `navmem generate`.

Evaluation at the end: closed loop, `navmem.eval` with the `hiermem` agent on RUN/checkpoints/latest,
over ``data.eval_per_house`` move-to episodes (A.1's band, ``data.eval_min_distance`` m and up) of
each val_unseen house of ``data.eval_houses``; SR and SPL with their 95% intervals and the
by-distance table go to RUN/eval.json (the full run under RUN/eval/closed_loop).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError
from navmem.policies.hiermem.trainable import POLICY_NAME, HierMemTrainConfig, TrainableHierMem, make_processor
from navmem.train.chunks import FlattenChunks
from navmem.train.config import TrainConfig
from navmem.train.recipe import DataBundle, EvalContext, Recipe, open_data_dir
from navmem.train.recipes.hiermem_data import HierMemDataConfig, episode_chunks, generate_cache, is_cache


def build_data(data: HierMemDataConfig, policy: HierMemTrainConfig, data_dir: Path | None,
               cache_dir: Path) -> DataBundle:
    """Chunks of the train split's samples to train on, of val_unseen for the held-out loss."""
    from navmem.data.loaders.imitation import ImitationDataset
    from navmem.train.recipes.hiermem_data import CachedReader

    reader: Any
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
    sources: tuple[str, ...] = (source,)
    if data.dagger_checkpoint:
        reader, sources = _with_dagger(reader, source, data, policy.image_size, Path(cache_dir).parent)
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
        from navmem.train.recipes.hiermem_dagger import is_dagger_rollout, repeat_for_share

        flags = [is_dagger_rollout(train.rows[c[0]]["episode_id"]) for c in chunks.items]
        chunks.items = repeat_for_share(chunks.items, flags, data.dagger_share)
    return DataBundle(train=chunks, collate=FlattenChunks(processor.collate),
                      val=episode_chunks(val, data.chunk) if val is not None else None, source=" + ".join(sources),
                      sources=sources)


def _with_dagger(reader: Any, source: str, data: HierMemDataConfig, image_size: int,
                 run_dir: Path) -> tuple[Any, tuple[str, ...]]:
    """`reader` chained with every DAgger round of ``data.dagger_checkpoint`` (generated under `run_dir` if needed)."""
    from navmem.train.recipes.hiermem_dagger import dagger_checkpoints, dagger_root, generate_dagger_cache
    from navmem.train.recipes.hiermem_data import CachedReader, ChainedReader

    readers, sources = [reader], [source]
    for k, checkpoint in enumerate(dagger_checkpoints(data), start=1):
        root = generate_dagger_cache(data, image_size, dagger_root(run_dir, k), checkpoint=checkpoint, round_index=k,
                                     log=lambda m: print(m, file=sys.stderr, flush=True))
        readers.append(CachedReader(root, image_size))
        sources.append(str(root))
    return ChainedReader(readers), tuple(sources)


def _drop_noisy(samples: Any) -> None:
    """Keep only the follower's own rollouts (perturbed ones have ids ending ``_n<k>`` or ``_p<k>``)."""
    import re

    samples.rows = [r for r in samples.rows if not re.search(r"_[np]\d+$", r["episode_id"])]
    if not samples.rows:
        raise NavmemError("data.serve_noisy=false leaves no training sample")


def eval_episodes(data: HierMemDataConfig, root: Path) -> Path:
    """The val_unseen move-to episodes of the closed-loop evaluation (as `navmem episodes` makes them)."""
    from navmem.data.moveto import MoveToConfig, sample_moveto, write_moveto_dataset
    from navmem.scene.splits import houses_of_split, parse_house_range

    path = root / "episodes.json.gz"
    if path.is_file():
        return path
    seeds = houses_of_split(parse_house_range(data.eval_houses), "val_unseen")
    if not seeds:
        raise NavmemError(f"data.eval_houses {data.eval_houses!r} holds no val_unseen house")
    result = sample_moveto(seeds, data.eval_per_house, 1, data.seed, MoveToConfig(min_distance=data.eval_min_distance),
                           frames_dir=root / "frames")
    return write_moveto_dataset(root, result)


def closed_loop(checkpoint: Path, episodes: Path, out: Path, workers: int) -> dict[str, Any]:
    """`navmem eval --agent hiermem --checkpoint CHECKPOINT` on `episodes` into `out`: the headline metrics."""
    from navmem.train.closed_loop import closed_loop as run_closed_loop

    summary = run_closed_loop("hiermem", checkpoint, episodes, out, workers, extra=("aggregate",))
    summary["by_distance"] = summary.pop("aggregate", {}).get("by_distance")
    return summary


def evaluate(policy: Any, ctx: EvalContext) -> dict[str, Any]:
    """Closed-loop SR/SPL on val_unseen episodes (module doc), and the held-out action accuracy."""
    from accelerate.utils import send_to_device

    from navmem.train.batches import fixed_batches

    out: dict[str, Any] = {}
    data = ctx.data.val
    if data is not None:
        correct = total = 0
        for batch in fixed_batches(data, ctx.data.collate, 16, 20):
            batch = send_to_device(batch, ctx.device)
            pred = policy.action_logits(batch).argmax(-1)
            correct += int((pred == batch["actions"]).sum())
            total += int(batch["actions"].shape[0])
        out["val_action_accuracy"] = correct / max(total, 1)
        out["val_samples"] = total
    section = ctx.config.get("data", {})
    cfg = HierMemDataConfig(**section) if isinstance(section, dict) else HierMemDataConfig()
    if cfg.eval_per_house == 0:
        return out
    latest = ctx.run_dir / "checkpoints" / "latest"
    if not latest.exists():
        return out
    step = latest.resolve().name
    episodes = eval_episodes(cfg, ctx.run_dir / "eval" / "episodes")
    out["closed_loop"] = closed_loop(latest, episodes, ctx.run_dir / "eval" / f"closed_loop_{step}", cfg.eval_workers)
    return out


RECIPE = Recipe(
    name="hiermem-cpu",
    summary="Move-to-Anything's hierarchical-memory policy, tiny configs, <= 15 min on 2 CPU cores",
    policy_name=POLICY_NAME,
    build_policy=TrainableHierMem,
    # docs/hiermem_runs.md: 48 px, a prompt without fixed words, R-Nav instructions (runs 2-3); the
    # auxiliary target and tied semantic heads, which are what made the random tower learn (runs 4-5)
    policy=HierMemTrainConfig(system_prompt="", task_text="", question_text="", aux_target_bins=5, aux_weight=0.5,
                              aux_semantic_weight=1.0, aux_semantic_tied=True),
    build_data=build_data,
    # 400 houses x 12 episodes, each rolled out by the follower, with random moves and with forward
    # pushes mixed in (run 6): about 8 minutes of generation on 2 cores, before the training's 15
    data=HierMemDataConfig(houses="0:400", episodes_per_house=12, sources="rnav", noisy_rollouts=1, push_rollouts=1),
    train=TrainConfig(steps=5500, batch_size=2, lr=1e-3, weight_decay=0.01, warmup_steps=100, min_lr_ratio=0.05,
                      clip_norm=1.0, checkpoint_every=500, keep_checkpoints=2, eval_every=500, eval_batches=8),
    evaluate=evaluate,
)
