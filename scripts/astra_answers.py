"""Read an astra checkpoint's answers on decision samples, teacher-forced: does it name the right kind
(frontier or target), and how far are its coordinates from the label?

    python scripts/astra_answers.py RUN/checkpoints/<step> DATA [--split train|val] [--chunks N] [--stride K]

DATA is what the run trained on (RUN/data, or its --data directory). Prints, per label kind, the share
of answers of the right kind and the median and <1 m share of the coordinate error (answers whose
argmax tokens parse), from every K-th chunk of the split (at most N chunks).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from collections import defaultdict
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("data", type=Path)
    parser.add_argument("--split", choices=("train", "val"), default="val")
    parser.add_argument("--chunks", type=int, default=60)
    parser.add_argument("--stride", type=int, default=1)
    args = parser.parse_args(argv)

    import torch

    from navmem.policies.astra.trainable import AstraTrainConfig, load_train_checkpoint
    from navmem.policies.coordinates import AnswerKind, parse_coordinate
    from navmem.train.recipes.astra_cpu import AstraDataConfig, build_data

    config = json.loads((args.checkpoint / "config.json").read_text())
    bundle = build_data(AstraDataConfig(**config["data"]), AstraTrainConfig(**config["policy"]), args.data,
                        args.checkpoint / "unused")
    chunks = bundle.val if args.split == "val" else bundle.train
    if chunks is None:
        print(f"{args.data}: no {args.split} samples", file=sys.stderr)
        return 2
    nav = load_train_checkpoint(args.checkpoint)
    kind_right: dict[str, list[bool]] = defaultdict(list)
    error: dict[str, list[float]] = defaultdict(list)
    with torch.no_grad():
        for i in list(range(0, len(chunks), max(1, args.stride)))[: args.chunks]:
            batch = bundle.collate([chunks[i]])
            out = nav(batch["input_ids"], frames=batch["frames"], labels=batch["labels"],
                      attention_mask=batch["attention_mask"], frame_index=batch.get("frame_index"))
            pred, gold = out.logits[:, :-1].argmax(-1), batch["labels"][:, 1:]
            for b in range(gold.shape[0]):
                keep = gold[b] != -100
                want, got = (parse_coordinate(nav.tokenizer.decode(t[keep].tolist())) for t in (gold[b], pred[b]))
                # as the agent reads an answer: the target only when it says so
                kind = "target" if want.ok and want.kind is AnswerKind.TARGET else "frontier"
                said = "target" if got.ok and got.kind is AnswerKind.TARGET else "frontier"
                kind_right[kind].append(said == kind)
                if want.ok and got.ok:
                    error[kind].append(math.hypot(want.x - got.x, want.y - got.y))
    for kind in ("frontier", "target"):
        right, err = kind_right[kind], error[kind]
        if not right:
            continue
        line = f"{kind}: {sum(right)}/{len(right)} answers of the right kind"
        if err:
            line += (f"; coordinate error median {statistics.median(err):.2f} m, "
                     f"{sum(e < 1 for e in err) / len(err):.1%} within 1 m ({len(err)} parsed)")
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
