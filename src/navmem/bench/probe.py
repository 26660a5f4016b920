"""linear probes of a vision backbone on val_unseen houses, against a random tower of the same architecture.

`navmem bench probe --backbone DIR` judges a vision tower before any policy runs on it. It renders
`--fit-frames` labelled views of the *train* houses of `--houses` and `--frames` views of its
*val_unseen* houses (never trained on) in memory with `navmem.data.pipelines.vision_frames.render_views`,
labels each patch with the majority category of its pixels and its mean depth, takes the patch grid of
`VisionBackbone.from_pretrained(DIR)` (no gradients, micro-batched), and fits the three linear probes
of `navmem.bench.linear_probes` (patch category accuracy, in-view mean AUC, depth AbsRel). The floor is
the same probes on a random-init tower of the same architecture (`VisionBackbone.from_config` of the
directory's config.json, seeded by `--seed`), run on the same frames; the summary line gives the
paired difference (pretrained - random) with 95 % intervals from a bootstrap over the test houses.

Output (`--json`): one line per tower, then a summary line with the checks against the targets
(`TARGETS`) and whether the tower beats the random one on every probe; exit status 1 when any fails.
Refused in one line: a directory that is not a model, a model other than a patch-grid ViT, truncated
or incomplete weights, a frame size not divisible by the backbone's patch size.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from navmem.errors import NavmemError

TARGETS = {"patch_acc": (">=", 0.80), "inview_auc": (">=", 0.90), "depth_absrel": ("<=", 0.15)}
MAX_FIT_PATCHES = 60_000  # patches the patch probes are fitted on (a seeded subsample beyond this)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of `navmem bench probe`."""
    parser.add_argument("--backbone", required=True, help="a vision model directory (config.json + weights)")
    parser.add_argument("--size", default=None,
                        help="frame size H,W or N (default: the config's image_size); divisible by the patch size")
    parser.add_argument("--frames", type=int, default=1000, help="test frames, from the val_unseen houses")
    parser.add_argument("--fit-frames", type=int, default=2000, help="frames the probes are fitted on (train houses)")
    parser.add_argument("--houses", default="0:250", help="house seeds A:B; train ones fit, val_unseen ones test")
    parser.add_argument("--fit-patches", type=int, default=MAX_FIT_PATCHES,
                        help="at most this many patches fit the patch probes (a seeded subsample)")
    parser.add_argument("--bootstrap", type=int, default=1000, help="bootstrap draws over the test houses")
    parser.add_argument("--batch", type=int, default=64, help="frames per backbone forward")
    parser.add_argument("--seed", type=int, default=0, help="views, subsample, bootstrap and the random tower")
    parser.add_argument("--json", action="store_true", help="one JSON line per tower, then a summary line")


# ----------------------------------------------------------------------------------- inputs
def load_backbone(directory: str) -> Any:
    """The pretrained tower of a local model directory, refused in one line when it is not one."""
    from transformers.utils import logging as hf_logging

    from navmem.policies.backbone import VisionBackbone

    hf_logging.disable_progress_bar()  # a bench prints its figures; no "Loading weights" bar on stderr
    path = Path(directory)
    if not path.is_dir():
        raise NavmemError(f"--backbone {directory!r}: not a directory")
    if not (path / "config.json").is_file():
        raise NavmemError(f"--backbone {directory!r}: no config.json, not a model directory")
    return VisionBackbone.from_pretrained(path)


def random_tower(directory: str, like: Any, seed: int) -> Any:
    """A random-init tower of the directory's architecture, with the pretrained tower's normalisation."""
    from transformers import AutoConfig

    from navmem.policies.backbone import VisionBackbone

    tower = VisionBackbone.from_config(AutoConfig.from_pretrained(directory), seed=seed)
    tower.image_mean.copy_(like.image_mean)
    tower.image_std.copy_(like.image_std)
    return tower


def trained_size(directory: str | Path) -> tuple[int, int] | None:
    """The (H, W) a tower directory's preprocessor_config.json resizes to (what it was trained on), if it says."""
    try:
        size = json.loads((Path(directory) / "preprocessor_config.json").read_text())["size"]
        return int(size["height"]), int(size["width"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def frame_size(text: str | None, backbone: Any, directory: str | Path | None = None) -> tuple[int, int]:
    """--size as (H, W): 'H,W', 'N', or the size the tower was trained on (its preprocessor_config.json,
    else its config's image_size); each side a multiple of the patch size."""
    trained = trained_size(directory) if directory is not None and text is None else None
    if trained is not None:
        size = trained
    elif text is None:
        side = getattr(backbone.model.config, "image_size", None)
        side = side[0] if isinstance(side, (list, tuple)) else side
        if not isinstance(side, int):
            raise NavmemError("--size: the backbone's config has no image_size; give --size H,W")
        size = (side, side)
    else:
        try:
            parts = [int(p) for p in str(text).split(",")]
        except ValueError:
            raise NavmemError(f"--size {text!r}: expected H,W or N (integers)") from None
        if len(parts) not in (1, 2):
            raise NavmemError(f"--size {text!r}: expected H,W or N")
        size = (parts[0], parts[-1])
    p = backbone.patch_size
    if any(not 16 <= s <= 2048 for s in size):
        raise NavmemError(f"--size {size[0]},{size[1]}: each side must lie in 16..2048")
    if size[0] % p or size[1] % p:
        raise NavmemError(f"--size {size[0]},{size[1]}: not divisible by the backbone's patch size {p}")
    return size


def split_houses(houses: range) -> tuple[list[int], list[int]]:
    """(train, val_unseen) house seeds of the range; refused when either is empty."""
    from navmem.scene.splits import split_of

    train = [h for h in houses if split_of(h) == "train"]
    val = [h for h in houses if split_of(h) == "val_unseen"]
    if not train or not val:
        raise NavmemError(
            f"--houses {houses.start}:{houses.stop} holds {len(train)} train and {len(val)} val_unseen houses; "
            "the probes need both (every fifth seed, 4, 9, 14, ..., is val_unseen)"
        )
    return train, val


def render(houses: list[int], frames: int, size: tuple[int, int], seed: int) -> dict[str, np.ndarray]:
    """`frames` labelled views spread evenly over `houses` (the first houses take the remainder)."""
    from navmem.data.pipelines.vision_frames import render_views
    from navmem.sim.base import SimConfig
    from navmem.sim.embedded import EmbeddedSimulator

    counts = [frames // len(houses) + (i < frames % len(houses)) for i in range(len(houses))]
    views, house = [], []
    sim = EmbeddedSimulator(SimConfig(width=size[1], height=size[0]))  # one renderer for every house
    try:
        for h, count in zip(houses, counts):
            if count:
                got = render_views(h, count, size, seed, sim=sim)
                views += got
                house += [h] * len(got)
    finally:
        sim.close()
    return {
        "rgb": np.stack([v.rgb for v in views]),
        "category": np.stack([v.category for v in views]),
        "depth": np.stack([v.depth for v in views]),
        "house": np.asarray(house),
    }


def features(backbone: Any, rgb: np.ndarray, batch: int) -> np.ndarray:
    """(N, H, W, 3) uint8 frames → (N, P, C) float32 patch features, row-major over the grid, no grad."""
    import torch

    from navmem.policies.backbone import frames_to_tensor

    out = []
    with torch.no_grad():
        for start in range(0, len(rgb), batch):
            grid = backbone(frames_to_tensor(rgb[start : start + batch]))  # (n, C, h, w)
            out.append(grid.flatten(2).transpose(1, 2).float().numpy())
    return np.concatenate(out)


# ----------------------------------------------------------------------------------- running
def probe_towers(towers: dict[str, Any], fit: dict, test: dict, args: argparse.Namespace) -> tuple[list, list, dict]:
    """Score every tower on the same frames; ([TowerScores], [intervals per tower], paired-difference intervals)."""
    from navmem.bench.linear_probes import ProbeSet, bootstrap, coverage, patch_labels, score_tower
    from navmem.data.pipelines.vision_frames import CATEGORY_NAMES

    n_classes = len(CATEGORY_NAMES)
    patch = next(iter(towers.values())).patch_size
    sets = {}
    for name, frames in (("fit", fit), ("test", test)):
        labels, depth = patch_labels(frames["category"], frames["depth"], patch, n_classes)
        sets[name] = (labels, depth, coverage(frames["category"], n_classes), frames["house"])
    scores, timing = [], []
    for tower in towers.values():
        t0 = time.perf_counter()
        fit_set = ProbeSet(features(tower, fit["rgb"], args.batch), *sets["fit"])
        test_set = ProbeSet(features(tower, test["rgb"], args.batch), *sets["test"])
        t1 = time.perf_counter()
        scores.append(score_tower(fit_set, test_set, n_classes, args.fit_patches, args.seed))
        timing.append({"features_s": round(t1 - t0, 2), "probe_s": round(time.perf_counter() - t1, 2)})
    per_tower, diff = bootstrap(scores, args.bootstrap, args.seed)
    for ci, t in zip(per_tower, timing):
        ci["timing"] = t
    return scores, per_tower, diff


def _check(metric: str, value: float) -> bool:
    op, target = TARGETS[metric]
    return bool(value >= target) if op == ">=" else bool(value <= target)


def run(args: argparse.Namespace) -> int:
    """Render, probe both towers, print one line per tower and the summary."""
    import torch

    from navmem.bench.linear_probes import metrics
    from navmem.data.pipelines.vision_frames import CATEGORY_NAMES
    from navmem.scene.splits import parse_house_range

    backbone = load_backbone(args.backbone)
    size = frame_size(args.size, backbone, args.backbone)
    train, val = split_houses(parse_house_range(args.houses))
    towers = {"pretrained": backbone, "random": random_tower(args.backbone, backbone, args.seed)}
    t0 = time.perf_counter()
    fit = render(train, args.fit_frames, size, args.seed)
    test = render(val, args.frames, size, args.seed)
    render_s = time.perf_counter() - t0
    scores, cis, diff_ci = probe_towers(towers, fit, test, args)
    shape = {
        "backbone": str(args.backbone), "model_type": backbone.model_type, "patch_size": backbone.patch_size,
        "hidden_size": backbone.hidden_size, "size": list(size), "grid": list(backbone.grid_size(*size)),
        "fit_frames": len(fit["house"]), "fit_houses": len(set(fit["house"].tolist())),
        "test_frames": len(test["house"]), "test_houses": len(set(test["house"].tolist())),
    }  # fmt: skip
    figures, lines = {}, []
    for (name, tower), s, ci in zip(towers.items(), scores, cis):
        m = metrics(s)
        figures[name] = m
        line = {"tower": name, **shape, "init_seed": args.seed if name == "random" else None}
        for key in ("patch_acc", "majority_acc", "inview_auc", "depth_absrel"):
            line[key] = round(m[key], 4)
            if key in ci:
                line[f"{key}_ci"] = [round(v, 4) for v in ci[key]]
        line["n_categories"] = len(s.categories)
        line["categories"] = [CATEGORY_NAMES[c] for c in s.categories]
        line |= ci["timing"]
        lines.append(line)
    pre, rnd = figures["pretrained"], figures["random"]
    diff = {k: round(pre[k] - rnd[k], 4) for k in TARGETS}
    beats = {k: bool(diff[k] < 0) if TARGETS[k][0] == "<=" else bool(diff[k] > 0) for k in TARGETS}
    checks = {k: _check(k, pre[k]) for k in TARGETS} | {"beats_random": all(beats.values())}
    summary = {
        "summary": True, "targets": {k: f"{op} {v}" for k, (op, v) in TARGETS.items()},
        "pretrained": {k: round(pre[k], 4) for k in TARGETS}, "random": {k: round(rnd[k], 4) for k in TARGETS},
        "diff": diff, "diff_ci": {k: [round(v, 4) for v in diff_ci[k]] for k in TARGETS}, "beats": beats,
        "checks": checks, "pass": all(checks.values()), "bootstrap": args.bootstrap, "seed": args.seed,
        "render_s": round(render_s, 2), "threads": torch.get_num_threads(),
    }  # fmt: skip
    if args.json:
        for line in lines:
            print(json.dumps(line), flush=True)
        print(json.dumps(summary), flush=True)
    else:
        print_table(lines, summary)
    return 0 if summary["pass"] else 1


def print_table(lines: list[dict], summary: dict) -> None:
    """A human-readable view of the same figures."""
    first = lines[0]
    print(f"{first['backbone']} ({first['model_type']}, patch {first['patch_size']}) at {first['size'][0]}x"
          f"{first['size'][1]}: fit {first['fit_frames']} frames of {first['fit_houses']} train houses, test "
          f"{first['test_frames']} frames of {first['test_houses']} val_unseen houses")  # fmt: skip
    for line in lines:
        print(f"{line['tower']:>10}  patch acc {line['patch_acc']:.3f} {line['patch_acc_ci']} (majority "
              f"{line['majority_acc']:.3f})  in-view AUC {line['inview_auc']:.3f} {line['inview_auc_ci']} over "
              f"{line['n_categories']} categories  depth AbsRel {line['depth_absrel']:.3f} {line['depth_absrel_ci']}")
    print("difference (pretrained - random):", json.dumps(summary["diff"]), "95% CI", json.dumps(summary["diff_ci"]))
    print("checks:", json.dumps(summary["checks"]), "pass" if summary["pass"] else "FAIL")
