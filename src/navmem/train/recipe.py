"""`Recipe`: what `navmem train RECIPE` trains, and the table of recipes (one module each, imported lazily).

A recipe names the policy (a builder taking its dataclass config), the data (a builder taking its
dataclass config, the policy config, the ``--data`` directory or None, and the run's cache
directory), the training config (`TrainConfig`: optimiser and schedule) and the evaluation run at
the end (a callable, or None), and optionally an export: ``export(policy, run_dir, step)``, called on
the main process after every checkpoint and once at the end, for artifacts beside the checkpoints
(the vision recipe's stock HF tower in RUN/backbone/). Every recipe module defines ``RECIPE``; `RECIPES` maps names to
modules, plain data, so `navmem train --list` needs no import of torch models.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torch.utils.data import Dataset

from navmem.errors import NavmemError
from navmem.train.config import TrainConfig

# recipe name -> (module defining RECIPE, one-line summary shown when the module is absent).
RECIPES: dict[str, tuple[str, str]] = {
    "toy-cpu": ("navmem.train.recipes.toy_cpu",
                "a small CNN action policy on Move-to-Anything's VLMB move-to steps; trains in seconds on CPU"),
    "hiermem-cpu": ("navmem.train.recipes.hiermem_cpu",
                    "Move-to-Anything's hierarchical-memory policy, tiny configs, <= 15 min on 2 CPU cores"),
    "astra-cpu": ("navmem.train.recipes.astra_cpu",
                  "AstraNav-Memory's compressed-memory navigator, tiny configs on a pretrained frozen DINOv3 "
                  "(cached features), 400x352 frames at 16x (12 tokens), <= 30 min on 2 CPU cores"),
    "astra-3b": ("navmem.train.recipes.astra_3b",
                 "AstraNav-Memory's setting: Qwen2.5-VL-3B + frozen DINOv3-ViT-B/16, 16x, 720x640, lr 1e-5, 2 epochs; GPUs"),
    "hiermem-7b": ("navmem.train.recipes.hiermem_7b",
                   "Move-to-Anything's setting on LLaVA-OneVision-Qwen2-7B (frozen SigLIP, Adam 3e-5, W=8, M=1568); GPUs"),
    "hiermem-0.5b": ("navmem.train.recipes.hiermem_0_5b",
                     "Move-to-Anything's setting on LLaVA-OneVision-Qwen2-0.5B (frozen SigLIP, Adam 3e-5, W=8, M=1568); GPUs"),
    "vision-cpu": ("navmem.train.recipes.vision_cpu",
                   "pretrains a vision tower on labelled renders of the train houses: AstraNav-Memory's DINOv3 ViT or "
                   "Move-to-Anything's SigLIP (policy.kind=dinov3|siglip), tiny sizes; writes RUN/backbone/ (HF)"),
}


@dataclass
class DataBundle:
    """The data a run trains on: torch datasets of samples, the collator, and where they came from."""

    train: Dataset
    collate: Callable[[list[Any]], Any]
    val: Dataset | None = None
    source: str = ""  # the dataset directory (given with --data, or generated under the run), for messages
    # every dataset directory read (``source``'s alone when empty): their meta/info.json fingerprint the data
    sources: tuple[str, ...] = ()


@dataclass
class EvalContext:
    """What a recipe's end-of-run evaluation gets besides the trained policy."""

    run_dir: Path
    data: DataBundle
    device: Any
    config: dict  # the run config (policy, data, train sections)


@dataclass(frozen=True)
class Recipe:
    """One trainable setting: policy, data, optimiser and schedule, evaluation."""

    name: str
    summary: str
    policy_name: str  # recorded in checkpoints: a checkpoint of another policy is refused
    build_policy: Callable[[Any], Any]  # policy config -> TrainablePolicy (an nn.Module)
    policy: Any  # the policy's dataclass config
    build_data: Callable[[Any, Any, Path | None, Path], DataBundle]  # (data cfg, policy cfg, --data, cache dir)
    data: Any  # the data builder's dataclass config
    train: TrainConfig
    evaluate: Callable[[Any, EvalContext], dict] | None = None
    # (policy, run dir, step) -> None: writes what a run leaves beside its checkpoints, atomically
    export: Callable[[Any, Path, int], None] | None = None
    # policy/data settings added after runs of this recipe existed, at those runs' values (`config_hash`)
    later_defaults: dict[str, dict[str, Any]] = field(default_factory=dict)
    # policy config -> the one the run records, hashes and builds: what it names made explicit (a
    # pretrained tower's absolute path and sha256, the frame size it fixes), or refused in one line
    prepare_policy: Callable[[Any], Any] | None = None

    def sections(self) -> dict[str, Any]:
        """The three config sections, keyed as on the command line."""
        return {"policy": self.policy, "data": self.data, "train": self.train}

    def with_sections(self, sections: dict[str, Any]) -> Recipe:
        """The same recipe with other section configs (after ``--set``)."""
        from dataclasses import replace

        return replace(self, policy=sections["policy"], data=sections["data"], train=sections["train"])


def open_data_dir(path: Path) -> Any:
    """The finished navmem dataset at ``--data`` PATH; NavmemError for a missing or empty directory,
    a file, or a directory that is not a (complete) dataset."""
    from navmem.data.store.dataset import open_dataset

    path = Path(path)
    if not path.exists():
        raise NavmemError(f"--data {path}: no such directory")
    if not path.is_dir():
        raise NavmemError(f"--data {path}: a file, not a dataset directory")
    if not any(path.iterdir()):
        raise NavmemError(f"--data {path}: an empty directory, not a navmem dataset")
    return open_dataset(path)


def resolve_recipe(name: str) -> Recipe:
    """The recipe called `name`, imported now; NavmemError for an unknown or not yet built one."""
    if name not in RECIPES:
        raise NavmemError(f"unknown recipe {name!r}; choose one of: {', '.join(RECIPES)} (navmem train --list)")
    module_name = RECIPES[name][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        raise NavmemError(f"recipe {name!r} is not built in this install (no module {module_name})") from None
    recipe = getattr(module, "RECIPE", None)
    if not isinstance(recipe, Recipe):
        raise NavmemError(f"recipe module {module_name} defines no RECIPE")
    return recipe


def recipe_lines() -> list[str]:
    """One line per recipe: name, summary, and whether it is available in this install."""
    width = max(len(n) for n in RECIPES)
    lines = []
    for name, (module_name, summary) in RECIPES.items():
        try:
            found = importlib.util.find_spec(module_name) is not None
        except ModuleNotFoundError:
            found = False
        lines.append(f"{name:<{width}}  {summary}" + ("" if found else "  [not built yet]"))
    return lines
