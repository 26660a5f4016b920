"""Calibrate the hiermem agent's `stop_threshold` on held-out samples: P(stop) against the follower's labels.

    python scripts/hiermem_stop_threshold.py RUN/checkpoints/<step> DATA [--exclude-houses 0:100] [--chunks N]

DATA is what the run trained on (its --data directory, or RUN/data). The samples are the val_unseen
rollouts of DATA (the follower's, and the perturbed ones the recipe serves) in houses outside
--exclude-houses, which should hold the evaluation's houses (the README's A.1 set: 0:100), so
that nothing of the evaluation is seen. Prints P(stop)'s rank separation (AUC), the precision and
recall of "P(stop) >= T" against the STOP labels for a range of T, and, as the last line, a JSON
object with the threshold of the best F1 (`navmem.policies.hiermem.calibration`). Pass it as
`navmem eval --agent hiermem --set stop_threshold=T`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("data", type=Path)
    parser.add_argument("--exclude-houses", default="0:100", help="house seeds A:B left out (the evaluation's)")
    parser.add_argument("--chunks", type=int, default=200, help="held-out chunks read, spread over the split")
    args = parser.parse_args(argv)

    import torch

    from navmem.cli.episodes import parse_house_range
    from navmem.policies.hiermem.calibration import best_threshold, rank_auc, threshold_table
    from navmem.policies.hiermem.trainable import HierMemTrainConfig, load_train_checkpoint
    from navmem.train.recipes.hiermem_cpu import build_data
    from navmem.train.recipes.hiermem_data import HierMemDataConfig

    torch.set_num_threads(1)
    config = json.loads((args.checkpoint / "config.json").read_text())
    data = HierMemDataConfig(**{**config["data"], "dagger_checkpoint": ""})  # the base data's held-out split
    policy_config = HierMemTrainConfig(**config["policy"])
    # DATA is read as it is; with no DAgger round nothing is generated, so no cache directory is used
    bundle = build_data(data, policy_config, args.data, Path("/nonexistent-cache"))
    if bundle.val is None:
        print(f"{args.data}: no val_unseen samples", file=sys.stderr)
        return 2
    excluded = set(parse_house_range(args.exclude_houses))
    items = [i for i in range(len(bundle.val)) if _house(bundle.val, i) not in excluded]
    if not items:
        print(f"no held-out chunk outside houses {args.exclude_houses}", file=sys.stderr)
        return 2
    step = max(1, len(items) // args.chunks)
    items = items[::step][: args.chunks]
    policy = load_train_checkpoint(args.checkpoint).eval()
    probs, labels = [], []
    with torch.no_grad():
        for start in range(0, len(items), 8):
            batch = bundle.collate([bundle.val[i] for i in items[start:start + 8]])
            probs.append(policy.action_logits(batch).float().softmax(-1)[:, 0])
            labels.append(batch["actions"] == 0)
    p, y = torch.cat(probs).numpy(), torch.cat(labels).numpy()
    houses = sorted({_house(bundle.val, i) for i in items})
    print(f"{len(y)} held-out samples ({int(y.sum())} STOP) from {len(items)} chunks of {len(houses)} val_unseen "
          f"houses outside {args.exclude_houses}; AUC of P(stop) {rank_auc(p, y):.3f}")
    print("| T | stops | precision | recall | F1 |")
    print("| --- | --- | --- | --- | --- |")
    rows = threshold_table(p, y)
    for r in rows:
        print(f"| {r.threshold:.2f} | {r.stops} | {r.precision:.3f} | {r.recall:.3f} | {r.f1:.3f} |")
    best = best_threshold(rows)
    print(json.dumps({"stop_threshold": best.threshold, "f1": round(best.f1, 4), "samples": len(y),
                      "stops": int(y.sum())}))
    return 0


def _house(chunks, index: int) -> int:
    """The house seed of a held-out chunk (its first sample's episode id, house_NNNNN_...)."""
    episode = chunks.samples.rows[chunks.items[index][0]]["episode_id"]
    return int(episode.split("_")[1])


if __name__ == "__main__":
    sys.exit(main())
