"""Reading the astra navigator's answers teacher-forced, and calibrating its target gate on them.

`read_answers(forward, batches, tokenizer)` runs the navigator on labelled decision batches and
keeps, per sample, whether every answer token's argmax is right (the training's held-out
"exact answers"); with a tokenizer it also reads each answer as the agent does: its kind (the
target only when the answer says so and parses), the coordinate error against the label when both
parse, and P(target kind) at the answer's kind word (the quantity `VLMAgentConfig.target_threshold`
gates on). `kind_threshold_table` then gives, per threshold, the precision, recall and F0.5 of the
"target" answers; `best_kind_threshold` picks the best F0.5 (precision weighted: a false target
ends a search with a wrong STOP, a missed one only delays it to a later decision).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

KIND_THRESHOLDS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
KINDS = ("frontier", "target")


@dataclass
class AnswerReading:
    """What `read_answers` saw: one loss per batch, the rest per sample."""

    losses: list[float] = field(default_factory=list)
    exact: list[bool] = field(default_factory=list)
    kind_right: dict[str, list[bool]] = field(default_factory=lambda: {k: [] for k in KINDS})
    error_m: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in KINDS})
    p_target: list[tuple[float, bool]] = field(default_factory=list)  # (P(target kind), label is a target)


def read_answers(forward: Callable[[dict[str, Any]], Any], batches: Iterable[dict[str, Any]],
                 tokenizer: Any | None = None) -> AnswerReading:
    """Teacher-forced answers of `forward` (an `AstraCollator` batch -> loss and logits) on `batches`
    (module doc); without a tokenizer only the losses and exact answers are read."""
    import torch

    from navmem.policies.astra.prompt import kind_prefix_ids
    from navmem.policies.coordinates import AnswerKind, parse_coordinate

    reading = AnswerReading()
    kind_ids = None
    if tokenizer is not None:
        frontier_ids, target_ids = kind_prefix_ids(tokenizer)
        kind_ids = torch.tensor([frontier_ids[-1], target_ids[-1]])
    with torch.no_grad():
        for batch in batches:
            out = forward(batch)
            reading.losses.append(float(out.loss))
            pred, gold = out.logits[:, :-1].argmax(-1), batch["labels"][:, 1:]
            mask = gold != -100
            reading.exact += [bool(x) for x in ((pred == gold) | ~mask).all(dim=1)]
            if kind_ids is None:
                continue
            for b in range(gold.shape[0]):
                keep = mask[b]
                want, got = (parse_coordinate(tokenizer.decode(t[keep].tolist())) for t in (gold[b], pred[b]))
                # as the agent reads an answer: the target only when it says so
                kind = "target" if want.ok and want.kind is AnswerKind.TARGET else "frontier"
                said = "target" if got.ok and got.kind is AnswerKind.TARGET else "frontier"
                reading.kind_right[kind].append(said == kind)
                at = torch.nonzero(keep & torch.isin(gold[b], kind_ids.to(gold.device))).flatten()
                if len(at):  # the first kind word of the answer
                    pair = torch.log_softmax(out.logits[b, int(at[0])].float(), -1)[kind_ids.to(out.logits.device)]
                    reading.p_target.append((float(torch.softmax(pair, -1)[1]), kind == "target"))
                if want.ok and got.ok:
                    reading.error_m[kind].append(math.hypot(want.x - got.x, want.y - got.y))
    return reading


@dataclass(frozen=True)
class KindThresholdRow:
    """One threshold's "target" answers against the labels."""

    threshold: float
    named: int
    precision: float
    recall: float
    f05: float


def kind_threshold_table(p_target: list[tuple[float, bool]],
                         thresholds: tuple[float, ...] = KIND_THRESHOLDS) -> list[KindThresholdRow]:
    """Precision, recall and F0.5 of "P(target) >= T" against the target labels, for each T."""
    positives = sum(t for _, t in p_target)
    rows = []
    for tau in thresholds:
        said = [(p >= tau, t) for p, t in p_target]
        tp = sum(s and t for s, t in said)
        named = sum(s for s, _ in said)
        precision, recall = tp / max(named, 1), tp / max(positives, 1)
        f = 1.25 * precision * recall / max(0.25 * precision + recall, 1e-9)
        rows.append(KindThresholdRow(tau, named, precision, recall, f))
    return rows


def best_kind_threshold(rows: list[KindThresholdRow]) -> KindThresholdRow:
    """The row of the best F0.5 (the lowest threshold among equals)."""
    best = rows[0]
    for row in rows[1:]:
        if row.f05 > best.f05:
            best = row
    return best
