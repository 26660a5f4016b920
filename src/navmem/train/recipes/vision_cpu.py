"""`vision-cpu`: pretrain a vision tower on labelled renders of the train houses, on CPU.

The tower is one of the two stock towers the policies freeze (``policy.kind``): AstraNav-Memory's
DINOv3 ViT or LLaVA-OneVision's SigLIP vision tower, which Move-to-Anything's policy uses, at the CPU
recipes' sizes (`navmem.policies.vision`). Its objective is supervised by the simulator's dense
labels: per-patch category, per-patch log depth and the categories in view, each through a linear
head (weights ``policy.*_weight``), with flip augmentation.

Data: the ``vision`` pipeline's labelled views (`navmem.data.pipelines.vision`). Without ``--data``,
``data.frames_per_house`` views of each *train* house of ``data.houses`` are generated at
``policy.image_height`` x ``policy.image_size`` (square when the height is 0) into RUN/data/train, and ``data.val_frames_per_house`` of each val_unseen house
into RUN/data/val_unseen (for the held-out loss and the end-of-run evaluation only), both reused or
resumed on a rerun; ``--data DIR`` trains on the train-split views of a dataset made by ``navmem
generate vision`` (its val_unseen views, if any, are held out). No view of a val_unseen house is
trained on.

Output: besides the checkpoints, RUN/backbone/ is the tower alone as a stock Hugging Face model
directory (`navmem.policies.vision.export`), rewritten in one rename with every checkpoint, so it
always holds the latest checkpoint's tower: ``AutoModel.from_pretrained(RUN/backbone)`` loads it with
no navmem code, ``--set policy.backbone=RUN/backbone`` hands it to a policy, and its navmem.json
records the sha256 of its weights.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from navmem.errors import NavmemError
from navmem.policies.vision.configuration import VisionPretrainConfig
from navmem.policies.vision.modeling import POLICY_NAME, VisionPretrainer, coverage, patch_targets
from navmem.train.batches import fixed_batches
from navmem.train.config import TrainConfig
from navmem.train.recipe import DataBundle, EvalContext, Recipe

BACKBONE_DIR = "backbone"


@dataclass(frozen=True)
class VisionDataConfig:
    """Which views the recipe renders when no ``--data`` is given."""

    houses: str = "0:250"  # house seeds A:B (B excluded): 200 train houses, 50 val_unseen held out
    frames_per_house: int = 128  # views of each train house (64 at first: twice as many helped every probe)
    val_frames_per_house: int = 8  # views of each val_unseen house (held-out loss and evaluation only)
    seed: int = 0

    def __post_init__(self) -> None:
        from navmem.scene.splits import parse_house_range

        try:
            parse_house_range(self.houses)
        except NavmemError as exc:
            raise NavmemError(f"data.houses: {exc}") from None
        if self.frames_per_house < 1 or self.val_frames_per_house < 0:
            raise NavmemError("data.frames_per_house must be >= 1 and data.val_frames_per_house >= 0")


class Views(Dataset):
    """The views of one split of a vision dataset at one size; a batch is read in one call (`__getitems__`)."""

    def __init__(self, root: Path, size: tuple[int, int], split: str) -> None:
        """Index the `split` views of `size` (H, W) in `root`."""
        from navmem.data.loaders.vision import VisionFrames

        self.frames = VisionFrames(root, size=size, splits=[split])

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self.frames[index]

    def __getitems__(self, indices: list[int]) -> list[dict[str, Any]]:
        # the DataLoader's batched fetch: each episode's frames decoded together, not once per view
        return self.frames.items(indices)


def collate(items: list[dict[str, Any]]) -> dict[str, torch.Tensor]:
    """A batch: frames (B, 3, S, S) float in [0, 1], category (B, S, S) int64, depth (B, S, S) float32 metres."""
    from navmem.data.loaders.vision import collate_views

    batch = collate_views(items)
    return {"frames": batch["rgb"].permute(0, 3, 1, 2).float() / 255.0, "category": batch["category"],
            "depth": batch["depth"]}


def generated_views(data: VisionDataConfig, size: tuple[int, int], split: str, root: Path) -> Path | None:
    """The vision dataset of `split`'s houses of ``data.houses`` under `root`, generated or resumed now
    (None when the config asks for no view of that split)."""
    from navmem.data.generation import generate_dataset
    from navmem.data.pipelines.vision import VisionConfig
    from navmem.data.store.layout import info_path
    from navmem.scene.house import scene_id_for_seed
    from navmem.scene.splits import parse_house_range, split_of

    count = data.frames_per_house if split == "train" else data.val_frames_per_house
    scenes = [scene_id_for_seed(h) for h in parse_house_range(data.houses) if split_of(h) == split]
    if count == 0 or not scenes:
        return None
    if not info_path(root).is_file():
        config = VisionConfig(seed=data.seed, sizes=f"{size[0]}x{size[1]}", views_per_house=count, split=split)
        generate_dataset("vision", scenes, config, root, progress=False)
    return root


def build_data(data: VisionDataConfig, policy: VisionPretrainConfig, data_dir: Path | None,
               cache_dir: Path) -> DataBundle:
    """Views of the train houses to train on, of the val_unseen ones for the held-out loss."""
    from navmem.data.pipelines.vision_frames import CATEGORY_NAMES
    from navmem.train.recipe import open_data_dir

    if policy.num_categories != len(CATEGORY_NAMES):
        raise NavmemError(f"policy.num_categories is {policy.num_categories}; the vision vocabulary has "
                          f"{len(CATEGORY_NAMES)} (CATEGORY_NAMES)")
    size = policy.frame_size
    if data_dir is not None:
        root = Path(data_dir)
        info = open_data_dir(root).info
        splits = info.get("splits") or {}
        train = Views(root, size, "train")
        val = Views(root, size, "val_unseen") if splits.get("val_unseen") else None
        return DataBundle(train=train, collate=collate, val=val, source=str(root))
    train_root = generated_views(data, size, "train", Path(cache_dir) / "train")
    if train_root is None:
        raise NavmemError(f"data.houses {data.houses!r} holds no train house")
    val_root = generated_views(data, size, "val_unseen", Path(cache_dir) / "val_unseen")
    val = Views(val_root, size, "val_unseen") if val_root is not None else None
    sources = (str(train_root),) + ((str(val_root),) if val_root is not None else ())
    return DataBundle(train=Views(train_root, size, "train"), collate=collate, val=val, source=str(train_root),
                      sources=sources)


def _auc(score: np.ndarray, label: np.ndarray) -> float:
    """Area under the ROC curve of `score` for binary `label` (ties share their rank)."""
    from scipy.stats import rankdata

    pos = float(label.sum())
    neg = len(label) - pos
    return float((rankdata(score)[label == 1].sum() - pos * (pos + 1) / 2) / (pos * neg))


def evaluate(policy: VisionPretrainer, ctx: EvalContext) -> dict[str, Any]:
    """The heads on every held-out view: patch category accuracy, depth AbsRel, mean in-view AUC.

    A quick reading of the run; `navmem bench probe` is the measure of a tower (fresh linear probes)."""
    from accelerate.utils import send_to_device

    c = policy.config
    data = ctx.data.val if ctx.data.val is not None else ctx.data.train
    correct = patches = 0
    rel_sum, rel_n = 0.0, 0
    scores, present = [], []
    for batch in fixed_batches(data, ctx.data.collate, 64, None):
        batch = send_to_device(batch, ctx.device)
        feats = policy.features(batch["frames"])
        hist, depth = patch_targets(batch["category"], batch["depth"], c.patch_size, c.num_categories)
        correct += int((policy.category_head(feats).argmax(-1) == hist.argmax(-1)).sum())
        patches += hist.shape[0] * hist.shape[1]
        pred = torch.exp(policy.depth_head(feats).squeeze(-1).float())
        ok = torch.isfinite(depth) & (depth > c.min_depth)
        rel_sum += float(((pred - depth).abs() / depth)[ok].sum())
        rel_n += int(ok.sum())
        scores.append(policy.inview_head(feats.mean(1)).float().cpu().numpy())
        present.append((coverage(batch["category"], c.num_categories) >= c.inview_threshold).cpu().numpy())
    s, p = np.concatenate(scores), np.concatenate(present)
    aucs = [_auc(s[:, k], p[:, k]) for k in range(1, c.num_categories) if 0 < p[:, k].sum() < len(p)]
    split = "val_unseen" if ctx.data.val is not None else "train"
    return {"split": split, "frames": len(data), "patch_accuracy": correct / max(1, patches),
            "depth_absrel": rel_sum / max(1, rel_n), "inview_auc": float(np.mean(aucs)) if aucs else None,
            "inview_categories": len(aucs)}


def export(policy: VisionPretrainer, run_dir: Path, step: int) -> None:
    """RUN/backbone/: the tower of step `step` (skipped when it already holds that step's, unchanged)."""
    import json

    from navmem.policies.vision.export import NAVMEM_FILE, export_backbone, weights_sha256

    target = Path(run_dir) / BACKBONE_DIR
    try:
        record = json.loads((target / NAVMEM_FILE).read_text())
        if record.get("step") == step and record.get("sha256") == weights_sha256(target):
            return
    except (OSError, ValueError, NavmemError):
        pass
    export_backbone(policy, target, step=step)


RECIPE = Recipe(
    name="vision-cpu",
    summary=("pretrains a vision tower on labelled renders of the train houses: AstraNav-Memory's DINOv3 ViT or "
             "Move-to-Anything's SigLIP (policy.kind=dinov3|siglip), tiny sizes; writes RUN/backbone/ (HF)"),
    policy_name=POLICY_NAME,
    build_policy=VisionPretrainer,
    policy=VisionPretrainConfig(),
    build_data=build_data,
    data=VisionDataConfig(),
    train=TrainConfig(steps=1400, batch_size=64, lr=1e-3, weight_decay=0.05, warmup_steps=50, min_lr_ratio=0.05,
                      checkpoint_every=100, eval_every=200, eval_batches=2),
    evaluate=evaluate,
    export=export,
    prepare_policy=VisionPretrainConfig.resolved,  # the run records the frame size and patch it trains at
    # non-square frames came after the first towers, which were square
    later_defaults={"policy": {"image_height": 0, "position_init": "random"}},
)
