"""`astra-cpu`: AstraNav-Memory's compressed-memory navigator on tiny configs, trained on 2 CPU cores.

No weights can be downloaded here, so the navigator starts from the tiny random Qwen2.5-VL (its
language model 128 wide, 4 layers) on a DINOv3 pretrained on the world's own renders: the tower of a
vision run (``policy.backbone``, default `astra_tower.DEFAULT_TOWER`; ``--set policy.backbone=`` runs on
the random tiny DINOv3 of `navmem.policies.astra.tiny` instead). The tower stays frozen (as
AstraNav-Memory's DINOv3) and its features are computed once per frame into caches beside the data
(``data.cache_features``, `navmem.train.recipes.astra_tower`); the compressor, Qwen's vision blocks and
the language model train (900 steps of 4 decisions at lr 1e-3). Frames are 400 x 352 (height x width:
720 x 640's aspect), which the 16x compressor turns into 12 tokens a frame (4x: 42, 64x: 4).

Data (`data` section), generated on the train houses of ``data.houses`` into RUN/data with
`navmem.data.generation` (resumable), or read from ``--data DIR`` (a directory holding ``frontier/``
and/or ``lifelong/`` datasets, as RUN/data does, or one such dataset):

- the frontier pipeline (OVON-style object search, `data/pipelines/frontier.py`) and the lifelong pipeline
  (GOAT-style memories, `data/pipelines/lifelong.py`), mixed as AstraNav-Memory mixes them;
- the decision sample as the released code builds it (`data.loaders.coordinate`): memory frames banked every
  ``bank_every`` steps (the current one always kept), at most ``memory`` of them, the pose text before
  each, and the decision's candidate frontiers listed with their coordinates (``max_frontiers``);
  the answer names a frontier or the target; with ``current_views=4`` the released code's four views
  90 degrees apart at the decision pose follow the memory (off here: the current frame is the last
  memory frame; `astra-3b` turns it on).

Evaluation at the end: the held-out answer loss and exact-answer accuracy on val_unseen samples, and
closed loop `navmem eval --agent astra --checkpoint RUN/checkpoints/latest --set planner=map` on
``data.eval_per_house`` object-goal episodes (`tasks/objectnav.py`) of each val_unseen house of
``data.eval_houses``, at the recipe's frame size; SR and SPL with their 95% intervals and the share
of answers that parsed go to RUN/eval.json (the full run under RUN/eval/closed_loop_<step>).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navmem.data.loaders.coordinate import MixedSamples
from navmem.errors import NavmemError
from navmem.policies.astra.trainable import POLICY_NAME, AstraTrainConfig, TrainableAstra
from navmem.train.chunks import FlattenChunks, SampleChunks, chunk_items
from navmem.train.config import TrainConfig
from navmem.train.recipe import DataBundle, EvalContext, Recipe, open_data_dir
from navmem.train.recipes.astra_tower import DEFAULT_TOWER

PIPELINES = ("frontier", "lifelong")


@dataclass(frozen=True)
class AstraDataConfig:
    """What the astra recipes train on and how a decision sample is built (module doc)."""

    houses: str = "0:150"  # house seeds A:B; val_unseen ones (seed % 5 == 4) give the held-out loss
    frontier_episodes_per_house: int = 4
    lifelong_houses: str = "0:60"  # the lifelong pipeline's houses (its episodes are long)
    lifelong_episodes_per_house: int = 1
    lifelong_memory_lengths: str = "50,100"  # steps per lifelong sample (GOAT-1M-50L/100L)
    memory: int = 50  # memory frames per sample, at most (after banking)
    chunk: int = 4  # consecutive decisions of one episode per batch item (their frames are encoded once)
    bank_every: int = 4  # one memory frame every k steps
    max_frontiers: int = 6  # candidate frontiers listed in the question (0: none)
    current_views: int = 0  # views all around each decision pose after the memory (released code: 4); 0 = none
    # Share of a frame's pixels at which a target counts as seen (the label turns to "target"); both pipelines.
    min_target_fraction: float = 0.004
    workers: int = 2  # generation workers
    seed: int = 0
    eval_houses: str = "0:100"
    eval_per_house: int = 2  # object-goal episodes per val_unseen house (0: no closed-loop evaluation)
    eval_workers: int = 2
    eval_max_steps: int = 500
    # a frozen tower directory's features computed once per frame, beside each dataset (false: the tower runs
    # in the loop on every batch)
    cache_features: bool = True

    def __post_init__(self) -> None:
        from navmem.scene.splits import parse_house_range

        for name in ("houses", "lifelong_houses", "eval_houses"):
            parse_house_range(getattr(self, name))
        if self.memory < 1 or self.bank_every < 1 or self.max_frontiers < 0 or self.workers < 1:
            raise NavmemError("data: memory, bank_every and workers must be >= 1, max_frontiers >= 0")
        if not 0 <= self.current_views <= 12:
            raise NavmemError(f"data.current_views must lie in 0..12 (4: the released code's), got {self.current_views}")
        if not (math.isfinite(self.min_target_fraction) and 0.0 < self.min_target_fraction < 1.0):
            raise NavmemError(f"data.min_target_fraction must lie in (0, 1), got {self.min_target_fraction}")
        self.memory_lengths()

    def memory_lengths(self) -> tuple[int, ...]:
        """The lifelong pipeline's memory lengths, parsed."""
        try:
            lengths = tuple(int(v) for v in self.lifelong_memory_lengths.split(","))
        except ValueError:
            lengths = ()
        if not lengths or min(lengths) < 1:
            raise NavmemError(f"data.lifelong_memory_lengths {self.lifelong_memory_lengths!r}: expected lengths "
                              f"like 50,100")
        return lengths


def episode_chunks(samples: MixedSamples, chunk: int) -> SampleChunks:
    """Up to `chunk` consecutive decision samples of one episode per item, in sample-id order (the
    decision order): their memories overlap, so a batch encodes each shared frame once (`AstraCollator`)."""
    groups: dict[str, list[tuple[str, int]]] = {}
    for i in range(len(samples)):
        episode, sample = samples.key_of(i)
        groups.setdefault(episode, []).append((sample, i))
    return SampleChunks(samples, chunk_items(groups, chunk))


def pipeline_configs(data: AstraDataConfig, policy: AstraTrainConfig) -> tuple[tuple[str, str, Any], ...]:
    """(pipeline, house range, its generation config) for the frontier and lifelong data of `data`."""
    from navmem.data.pipelines.frontier_config import FrontierConfig
    from navmem.data.pipelines.lifelong import LifelongConfig

    height, width = policy.frame_size
    return (
        ("frontier", data.houses, FrontierConfig(seed=data.seed, episodes_per_house=data.frontier_episodes_per_house,
                                                  size=width, height=height, current_views=data.current_views,
                                                  min_target_fraction=data.min_target_fraction)),
        ("lifelong", data.lifelong_houses, LifelongConfig(
            seed=data.seed, episodes_per_house=data.lifelong_episodes_per_house, size=width, height=height,
            memory_lengths=data.memory_lengths(), min_subtasks=3, max_subtasks=5, current_views=data.current_views,
            min_target_fraction=data.min_target_fraction)),
    )


def generate_data(data: AstraDataConfig, policy: AstraTrainConfig, root: Path) -> dict[str, Path]:
    """The frontier and lifelong datasets of `data` under `root` (made or finished now), at the policy's frame size."""
    from navmem.data.generation import generate_dataset
    from navmem.scene.splits import parse_houses

    made = {}
    for name, houses, config in pipeline_configs(data, policy):
        out = root / name
        summary = generate_dataset(name, parse_houses(houses), config, out, workers=data.workers, progress=False,
                                   log=lambda m: print(m, file=sys.stderr, flush=True))
        print(f"data {name}: {summary.format().splitlines()[0]}", file=sys.stderr, flush=True)
        made[name] = out
    return made


def _dataset_dirs(data_dir: Path) -> dict[str, Path]:
    """``--data``: a directory of frontier/ and lifelong/ datasets, or one dataset."""
    found = {n: data_dir / n for n in PIPELINES if (data_dir / n / "meta" / "info.json").is_file()}
    return found or {"given": data_dir}


def build_data(data: AstraDataConfig, policy: AstraTrainConfig, data_dir: Path | None, cache_dir: Path) -> DataBundle:
    """Decision samples of the train split to train on, of val_unseen for the held-out loss."""
    from navmem.data.loaders.coordinate import CoordinateDataset
    from navmem.policies.astra.processing import AstraCollator

    from navmem.train.recipes.astra_tower import caches_features, feature_caches, run_tower

    tower = run_tower(policy)  # before any data is made: a missing tower stops the run at once
    cached = caches_features(policy, data, tower)
    dirs = _dataset_dirs(Path(data_dir)) if data_dir is not None else generate_data(data, policy, Path(cache_dir))
    readers = [open_data_dir(p) for p in dirs.values()]
    kw = dict(frame_size=policy.frame_size, memory_lengths=[data.memory], seed=data.seed, bank_every=data.bank_every,
              max_frontiers=data.max_frontiers, current_views=data.current_views > 0, pixels=not cached)
    parts = [(CoordinateDataset(r, splits=["train"], **kw), CoordinateDataset(r, splits=["val_unseen"], **kw))
             for r in readers]
    train, val = MixedSamples([t for t, _ in parts]), MixedSamples([v for _, v in parts])
    if not len(train):
        raise NavmemError(f"{', '.join(map(str, dirs.values()))}: no train-split decision sample")
    # one memory length, not a draw: the samples show the same frames at every epoch, so a cache of them holds
    features = feature_caches(tower, policy, list(zip(dirs.values(), readers, parts))) if cached else None
    tokens = _tokens_per_frame(policy)
    from navmem.policies.astra.tiny import tiny_tokenizer

    tokenizer = tiny_tokenizer() if policy.base == "tiny" else _stock_tokenizer(policy)
    sources = tuple(str(p) for p in dirs.values())
    collate = FlattenChunks(AstraCollator(tokenizer, tokens, features=features))
    return DataBundle(train=episode_chunks(train, data.chunk), collate=collate,
                      val=episode_chunks(val, data.chunk) if len(val) else None, source=" + ".join(sources),
                      sources=sources)


def _tokens_per_frame(policy: AstraTrainConfig) -> int:
    from navmem.policies.astra.vision import tokens_per_frame

    # the tiny and the stock parts share the geometry: backbone patch 16, Qwen patch 14, 2 x 2 merger
    return int(tokens_per_frame(policy.frame_height, policy.frame_width, policy.rate))


def _stock_tokenizer(policy: AstraTrainConfig) -> Any:
    from navmem.policies.astra.processing import NavProcessor

    return NavProcessor.from_pretrained(policy.vlm).tokenizer


def answer_accuracy(policy: Any, ctx: EvalContext, batches: int = 8) -> dict[str, Any]:
    """Held-out answer loss, and the share of val samples whose greedy answer tokens are all right."""
    from accelerate.utils import send_to_device

    from navmem.policies.astra.calibration import read_answers
    from navmem.train.batches import fixed_batches

    if ctx.data.val is None:
        return {}
    reading = read_answers(policy.forward_batch, (send_to_device(batch, ctx.device) for batch in
                                                  fixed_batches(ctx.data.val, ctx.data.collate, 1, batches)))
    losses, right, total = reading.losses, sum(reading.exact), len(reading.exact)
    return {"val_answer_loss": sum(losses) / max(len(losses), 1), "val_exact_answers": right / max(total, 1),
            "val_samples": total}


def eval_episodes(data: AstraDataConfig, policy: AstraTrainConfig, root: Path) -> Path:
    """The val_unseen object-goal episodes of the closed-loop evaluation (as `navmem episodes --task objectnav`)."""
    from navmem.episode import save_episodes
    from navmem.scene.house import scene_id_for_seed
    from navmem.scene.splits import houses_of_split, parse_house_range
    from navmem.tasks.objectnav import ObjectNavConfig, sample_objectnav

    path = root / "episodes.json.gz"
    if path.is_file():
        return path
    scenes = houses_of_split([scene_id_for_seed(s) for s in parse_house_range(data.eval_houses)], "val_unseen")
    if not scenes:
        raise NavmemError(f"data.eval_houses {data.eval_houses!r} holds no val_unseen house")
    result = sample_objectnav(scenes, data.eval_per_house, data.seed, ObjectNavConfig(size=policy.frame_width))
    save_episodes(path, result.episodes)
    return path


def closed_loop(checkpoint: Path, episodes: Path, out: Path, policy: AstraTrainConfig,
                data: AstraDataConfig) -> dict[str, Any]:
    """`navmem eval --agent astra --checkpoint CHECKPOINT --set planner=map` on `episodes`: the headline metrics."""
    from navmem.sim.base import SimConfig
    from navmem.train.closed_loop import closed_loop as run_closed_loop

    # "vlm", the astra agent's first name: the eval run records it, so runs made before keep their files
    return run_closed_loop("vlm", checkpoint, episodes, out, data.eval_workers, options={"planner": "map"},
                           extra=("answers",), max_steps=data.eval_max_steps,
                           sim=SimConfig(width=policy.frame_width, height=policy.frame_height))


def evaluate(policy: Any, ctx: EvalContext) -> dict[str, Any]:
    """Held-out answers, then closed-loop SR/SPL on val_unseen object-goal episodes (module doc)."""
    out = answer_accuracy(policy, ctx)
    sections = ctx.config
    data = AstraDataConfig(**sections["data"]) if isinstance(sections.get("data"), dict) else AstraDataConfig()
    cfg = policy.config
    latest = ctx.run_dir / "checkpoints" / "latest"
    if data.eval_per_house == 0 or not latest.exists():
        return out
    step = latest.resolve().name
    episodes = eval_episodes(data, cfg, ctx.run_dir / "eval" / "objectnav")
    out["closed_loop"] = closed_loop(latest, episodes, ctx.run_dir / "eval" / f"closed_loop_{step}", cfg, data)
    return out


# Settings added after the first astra-cpu runs (A1-A3), at their values then: those runs still resume.
# (policy.backbone is not among them: it existed, recorded as the stock hub id, which the tiny base reads
# as its random tiny tower; `--set policy.backbone=facebook/dinov3-vitb16-pretrain-lvd1689m` resumes them.)
LATER_DEFAULTS = {"data": {"current_views": 0, "min_target_fraction": 0.004, "cache_features": True},
                  "policy": {"kind_weight": 1.0, "train_backbone": False, "backbone_sha256": ""}}

RECIPE = Recipe(
    name="astra-cpu",
    summary=("AstraNav-Memory's compressed-memory navigator, tiny configs on a pretrained frozen DINOv3 "
             "(cached features), 400x352 frames at 16x (12 tokens), <= 30 min on 2 CPU cores"),
    policy_name=POLICY_NAME,
    build_policy=TrainableAstra,
    # a 128-wide, 4-layer language model at lr 1e-3: the 64-wide, 2-layer one at 5e-4 never learned
    # to name the target in 900 steps (held-out loss 0.81); this one starts to by step 839 (0.74)
    policy=AstraTrainConfig(hidden_size=128, intermediate_size=256, num_hidden_layers=4, backbone=DEFAULT_TOWER),
    build_data=build_data,
    data=AstraDataConfig(),
    train=TrainConfig(steps=900, batch_size=1, lr=1e-3, weight_decay=0.01, warmup_steps=100, min_lr_ratio=0.05,
                      clip_norm=1.0, checkpoint_every=500, keep_checkpoints=2, eval_every=500, eval_batches=8),
    evaluate=evaluate,
    later_defaults=LATER_DEFAULTS,
)
