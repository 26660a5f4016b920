"""Read an astra checkpoint's answers on decision samples, teacher-forced: does it name the right kind
(frontier or target), and how far are its coordinates from the label?

    python scripts/astra_answers.py RUN/checkpoints/<step> DATA [--split train|val] [--chunks N] [--stride K]
                                    [--kind-threshold]

DATA is what the run trained on (RUN/data, or its --data directory). Prints, per label kind, the share
of answers of the right kind and the median and <1 m share of the coordinate error (answers whose
argmax tokens parse), from every K-th chunk of the split (at most N chunks).

--kind-threshold also reads P(target kind) at each answer's kind word (the quantity the vlm agent's
`target_threshold` gates on) and prints, per threshold, the target answers' precision and recall, and
the threshold with the best F0.5 (precision weighted: a false target ends a search with a wrong STOP,
a missed one only delays it to a later decision). Pick the agent's setting here, on held-out houses.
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
    parser.add_argument("--kind-threshold", action="store_true", help="calibrate the agent's target_threshold")
    args = parser.parse_args(argv)

    import torch

    from navmem.policies.astra.prompt import kind_prefix_ids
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
    frontier_ids, target_ids = kind_prefix_ids(nav.tokenizer)
    kind_ids = torch.tensor([frontier_ids[-1], target_ids[-1]])
    p_target: list[tuple[float, bool]] = []  # (P(target kind), label is a target)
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
                at = torch.nonzero(keep & torch.isin(gold[b], kind_ids)).flatten()
                if len(at):  # the first kind word of the answer
                    pair = torch.log_softmax(out.logits[b, int(at[0])].float(), -1)[kind_ids]
                    p_target.append((float(torch.softmax(pair, -1)[1]), kind == "target"))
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
    if args.kind_threshold:
        print_thresholds(p_target)
    return 0


def print_thresholds(p_target: list[tuple[float, bool]]) -> None:
    """Precision, recall and F0.5 of 'target' answers gated at each threshold; the best F0.5 last."""
    positives = sum(t for _, t in p_target)
    best = (-1.0, 0.0)
    print(f"P(target) on {len(p_target)} answers ({positives} target labels)")
    print("| threshold | target answers | precision | recall | F0.5 |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for tau in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95):
        said = [(p >= tau, t) for p, t in p_target]
        tp = sum(s and t for s, t in said)
        named = sum(s for s, _ in said)
        precision, recall = tp / max(named, 1), tp / max(positives, 1)
        f = 1.25 * precision * recall / max(0.25 * precision + recall, 1e-9)
        print(f"| {tau:.2f}{' (about greedy)' if tau == 0.5 else ''} | {named} | {precision:.3f} | {recall:.3f} | {f:.3f} |")
        if f > best[0]:
            best = (f, tau)
    print(f"best F0.5 {best[0]:.3f} at target_threshold={best[1]:.2f}")


if __name__ == "__main__":
    raise SystemExit(main())
