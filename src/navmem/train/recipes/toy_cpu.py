"""`toy-cpu`: the small CNN action policy (`navmem.policies.toy.modeling`) on vlmb move-to steps, on CPU.

Data: without ``--data``, a vlmb dataset over houses ``data.houses`` is generated into RUN/data
(small renders, ground-truth enrichment) and reused on a rerun; with ``--data DIR`` any finished
navmem dataset with action samples is used. Samples of train houses train; those of val_unseen
houses (every fifth seed) give the held-out loss and the end-of-run evaluation (accuracy of the
predicted action against the shortest-path follower's, and the mean loss, over every held-out step).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from navmem.errors import NavmemError
from navmem.train.batches import fixed_batches
from navmem.train.config import TrainConfig
from navmem.train.recipe import DataBundle, EvalContext, Recipe, open_data_dir
from navmem.policies.toy.modeling import POLICY_NAME, ToyActionPolicy, ToyPolicyConfig


@dataclass(frozen=True)
class ToyDataConfig:
    """What data the toy recipe generates when no ``--data`` is given."""

    houses: str = "0:10"  # house seeds A:B (B excluded); val_unseen ones are held out
    episodes_per_house: int = 4
    render_size: int = 48  # rendered frame size; the policy resizes to policy.frame_size
    min_target_pixels: int = 4  # small renders show small targets
    seed: int = 0

    def __post_init__(self) -> None:
        from navmem.scene.splits import parse_house_range

        if len(parse_house_range(self.houses)) == 0:
            raise NavmemError(f"data.houses {self.houses!r} selects no house")
        if self.episodes_per_house < 1 or self.render_size < 8:
            raise NavmemError("data.episodes_per_house must be >= 1 and data.render_size >= 8")


def generated_dataset(config: ToyDataConfig, cache_dir: Path) -> Path:
    """The vlmb dataset of `config` under `cache_dir`, generated (or resumed) unless already complete."""
    from navmem.data.generation import generate_dataset
    from navmem.data.pipelines.vlmb import VlmbConfig
    from navmem.data.store.layout import info_path
    from navmem.scene.house import scene_id_for_seed
    from navmem.scene.splits import parse_house_range

    if not info_path(cache_dir).is_file():
        vlmb = VlmbConfig(seed=config.seed, episodes_per_house=config.episodes_per_house,
                          frame_size=config.render_size, min_target_pixels=config.min_target_pixels)
        scenes = [scene_id_for_seed(seed) for seed in parse_house_range(config.houses)]
        generate_dataset("vlmb", scenes, vlmb, cache_dir, progress=False)
    return cache_dir


def build_data(data: ToyDataConfig, policy: ToyPolicyConfig, data_dir: Path | None, cache_dir: Path) -> DataBundle:
    """Action samples of the train split to train on, of val_unseen for the held-out loss."""
    from navmem.data.loaders.action import ActionCollator, ActionDataset

    root = Path(data_dir) if data_dir is not None else generated_dataset(data, cache_dir)
    dataset = open_data_dir(root)
    size = (policy.frame_size, policy.frame_size)
    train = ActionDataset(dataset, max_history=policy.history, frame_size=size, seed=data.seed, splits=["train"])
    if len(train) == 0:
        raise NavmemError(f"{root}: the dataset holds no action samples of the train split "
                          f"(splits {dataset.info.get('splits')}, pipeline {dataset.info.get('pipeline')!r})")
    val = ActionDataset(dataset, max_history=policy.history, frame_size=size, seed=data.seed, splits=["val_unseen"])
    return DataBundle(train=train, collate=ActionCollator(), val=val if len(val) else None, source=str(root))


def evaluate(policy: ToyActionPolicy, ctx: EvalContext) -> dict[str, Any]:
    """Action accuracy and mean loss over every held-out sample (train samples when there are none)."""
    from accelerate.utils import send_to_device

    data = ctx.data.val if ctx.data.val is not None else ctx.data.train
    correct = total = 0
    loss_sum = 0.0
    for batch in fixed_batches(data, ctx.data.collate, 64, None):
        batch = send_to_device(batch, ctx.device)
        logits = policy.logits(batch)
        n = int(batch["actions"].shape[0])
        loss_sum += float(torch.nn.functional.cross_entropy(logits.float(), batch["actions"], reduction="sum"))
        correct += int((logits.argmax(-1) == batch["actions"]).sum())
        total += n
    split = "val_unseen" if ctx.data.val is not None else "train"
    return {"split": split, "samples": total, "accuracy": correct / total, "loss": loss_sum / total}


RECIPE = Recipe(
    name="toy-cpu",
    summary="a small CNN action policy on Move-to-Anything's VLMB move-to steps; trains in seconds on CPU",
    policy_name=POLICY_NAME,
    build_policy=ToyActionPolicy,
    policy=ToyPolicyConfig(),
    build_data=build_data,
    data=ToyDataConfig(),
    train=TrainConfig(steps=60, batch_size=16, lr=3e-3, warmup_steps=5, checkpoint_every=20, eval_every=20,
                      eval_batches=2),
    evaluate=evaluate,
)
