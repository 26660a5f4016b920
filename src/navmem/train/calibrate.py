"""Calibrating a trained checkpoint's decision thresholds on held-out samples of the data it trained on.

- `calibrate_stop`: the hiermem agent's `stop_threshold`. The samples are the val_unseen rollouts of
  DATA (the follower's, and the perturbed ones the recipe serves) in houses outside
  `exclude_houses`, which should hold the evaluation's houses, so that nothing of the evaluation is
  seen. P(stop) against the follower's STOP labels: its rank separation (AUC), the precision and
  recall of "P(stop) >= T" for a range of T, and the T of the best F1
  (`navmem.policies.hiermem.calibration`).
- `calibrate_target`: the astra agent's `target_threshold`, from its answers teacher-forced on
  every K-th chunk of a split (`navmem.policies.astra.calibration`): per label kind the share of
  answers of the right kind and the coordinate error, then the target answers' precision and
  recall per threshold and the T of the best F0.5.

Each returns a `Calibration`: the lines to print (the last a JSON object) and that JSON result.
DATA is what the run trained on (RUN/data, or its --data directory).
"""

from __future__ import annotations

import json
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError


@dataclass(frozen=True)
class Calibration:
    """What a calibration prints (its JSON result last) and the result itself."""

    lines: tuple[str, ...]
    result: dict[str, Any]


def calibrated_step(checkpoint: str | Path) -> Path:
    """The step directory a calibration of `checkpoint` (RUN, RUN/checkpoints/latest or a step) is for, as its
    result records it (an evaluation uses the result only for that step); a bare saved policy stands for itself."""
    from navmem.policies.loading import step_dir

    step = step_dir(checkpoint)
    return step if step is not None else Path(checkpoint).resolve()


def calibration_path(run: Path, what: str) -> Path:
    """Where a run's calibration result lives: RUN/calibration_<what>.json, beside RUN/checkpoints/."""
    return Path(run) / f"calibration_{what}.json"


def write_calibration(path: Path, what: str, checkpoint: str | Path, calibration: Calibration,
                      sample: bool = False) -> None:
    """`calibration` of `checkpoint` as RUN/calibration_<what>.json records it (atomically): what, the step, the
    result, and for the stop whether the agent draws its moves (``sample``; the hiermem agent's module doc)."""
    from navmem.files import atomic_write_json

    record = {"calibrate": what, "checkpoint": str(calibrated_step(checkpoint)), **calibration.result}
    if what == "stop":
        record["sample"] = bool(sample)
    atomic_write_json(Path(path), record)


def _train_config(checkpoint: Path) -> tuple[Path, dict[str, Any]]:
    """The saved policy a checkpoint (a run, its latest or step checkpoint) names, and the sections
    (data, policy, train) it was trained with."""
    from navmem.policies.loading import saved_policy_dir
    from navmem.policies.pretrained import TRAIN_CONFIG_FILE

    saved = saved_policy_dir(checkpoint)
    path = saved / TRAIN_CONFIG_FILE
    if not path.is_file():
        raise NavmemError(f"{checkpoint}: not a navmem train checkpoint (no {TRAIN_CONFIG_FILE})")
    return saved, json.loads(path.read_text())


def calibrate_stop(checkpoint: str | Path, data: str | Path, exclude_houses: str = "0:100",
                   chunks: int = 200) -> Calibration:
    """The hiermem stop threshold of best F1 on held-out chunks outside `exclude_houses` (module doc)."""
    import torch

    from navmem.policies.hiermem.calibration import best_threshold, rank_auc, threshold_table
    from navmem.policies.hiermem.trainable import HierMemTrainConfig
    from navmem.policies.loading import load_policy
    from navmem.scene.splits import parse_house_range
    from navmem.train.recipes.hiermem_bundle import build_data
    from navmem.train.recipes.hiermem_data import HierMemDataConfig

    checkpoint, data = Path(checkpoint), Path(data)
    saved, config = _train_config(checkpoint)
    # the base data's held-out split, read as it is: with no DAgger round nothing is generated, so no cache
    # directory is used, and a few hundred chunks are not worth a feature cache over the whole data
    data_config = HierMemDataConfig(**{**config["data"], "dagger_checkpoint": "", "cache_features": False})
    bundle = build_data(data_config, HierMemTrainConfig(**config["policy"]), data, Path("/nonexistent-cache"))
    if bundle.val is None:
        raise NavmemError(f"{data}: no val_unseen samples")
    excluded = set(parse_house_range(exclude_houses))
    items = [i for i in range(len(bundle.val)) if _house(bundle.val, i) not in excluded]
    if not items:
        raise NavmemError(f"no held-out chunk outside houses {exclude_houses}")
    items = items[::max(1, len(items) // chunks)][:chunks]
    policy = load_policy(saved, "hiermem")
    probs, labels = [], []
    with torch.no_grad():
        for start in range(0, len(items), 8):
            batch = bundle.collate([bundle.val[i] for i in items[start:start + 8]])
            probs.append(policy.action_logits(batch).float().softmax(-1)[:, 0])
            labels.append(batch["actions"] == 0)
    p, y = torch.cat(probs).numpy(), torch.cat(labels).numpy()
    houses = sorted({_house(bundle.val, i) for i in items})
    lines = [f"{len(y)} held-out samples ({int(y.sum())} STOP) from {len(items)} chunks of {len(houses)} val_unseen "
             f"houses outside {exclude_houses}; AUC of P(stop) {rank_auc(p, y):.3f}",
             "| T | stops | precision | recall | F1 |", "| --- | --- | --- | --- | --- |"]
    rows = threshold_table(p, y)
    lines += [f"| {r.threshold:.2f} | {r.stops} | {r.precision:.3f} | {r.recall:.3f} | {r.f1:.3f} |" for r in rows]
    best = best_threshold(rows)
    result = {"stop_threshold": best.threshold, "f1": round(best.f1, 4), "samples": len(y), "stops": int(y.sum())}
    return Calibration((*lines, json.dumps(result)), result)


def _house(chunks: Any, index: int) -> int:
    """The house seed of a held-out chunk (its first sample's episode id, house_NNNNN_...)."""
    episode = chunks.samples.rows[chunks.items[index][0]]["episode_id"]
    return int(episode.split("_")[1])


def calibrate_target(checkpoint: str | Path, data: str | Path, split: str = "val", chunks: int = 60,
                     stride: int = 1) -> Calibration:
    """The astra target threshold of best F0.5 from answers on every `stride`-th chunk of `split` (module doc)."""
    from navmem.policies.astra.calibration import KINDS, best_kind_threshold, kind_threshold_table, read_answers
    from navmem.policies.astra.trainable import AstraTrainConfig
    from navmem.policies.loading import load_policy
    from navmem.train.recipes.astra_cpu import AstraDataConfig, build_data

    checkpoint, data = Path(checkpoint), Path(data)
    saved, config = _train_config(checkpoint)
    bundle = build_data(AstraDataConfig(**config["data"]), AstraTrainConfig(**config["policy"]), data,
                        checkpoint / "unused")
    samples = bundle.val if split == "val" else bundle.train
    if samples is None:
        raise NavmemError(f"{data}: no {split} samples")
    nav = load_policy(saved, "astra")

    def forward(batch: dict[str, Any]) -> Any:
        return nav(batch["input_ids"], frames=batch.get("frames"), labels=batch["labels"],
                   attention_mask=batch["attention_mask"], frame_index=batch.get("frame_index"),
                   backbone_features=batch.get("backbone_features"))

    picked = list(range(0, len(samples), max(1, stride)))[:chunks]
    reading = read_answers(forward, (bundle.collate([samples[i]]) for i in picked), nav.tokenizer)
    lines, kinds = [], {}
    for kind in KINDS:
        right, err = reading.kind_right[kind], reading.error_m[kind]
        if not right:
            continue
        kinds[kind] = {"answers": len(right), "right_kind": sum(right)}
        line = f"{kind}: {sum(right)}/{len(right)} answers of the right kind"
        if err:
            kinds[kind] |= {"median_error_m": round(statistics.median(err), 4),
                            "within_1m": round(sum(e < 1 for e in err) / len(err), 4), "parsed": len(err)}
            line += (f"; coordinate error median {statistics.median(err):.2f} m, "
                     f"{sum(e < 1 for e in err) / len(err):.1%} within 1 m ({len(err)} parsed)")
        lines.append(line)
    if not reading.p_target:
        raise NavmemError(f"{data}: no answer of the {split} split has a kind word to calibrate on")
    positives = sum(t for _, t in reading.p_target)
    lines += [f"P(target) on {len(reading.p_target)} answers ({positives} target labels)",
              "| threshold | target answers | precision | recall | F0.5 |", "| ---: | ---: | ---: | ---: | ---: |"]
    rows = kind_threshold_table(reading.p_target)
    lines += [f"| {r.threshold:.2f}{' (about greedy)' if r.threshold == 0.5 else ''} | {r.named} | "
              f"{r.precision:.3f} | {r.recall:.3f} | {r.f05:.3f} |" for r in rows]
    best = best_kind_threshold(rows)
    lines.append(f"best F0.5 {best.f05:.3f} at target_threshold={best.threshold:.2f}")
    result = {"target_threshold": best.threshold, "f05": round(best.f05, 4), "answers": len(reading.p_target),
              "targets": positives, "kinds": kinds}
    return Calibration((*lines, json.dumps(result)), result)
