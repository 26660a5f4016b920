"""Calibrating the hiermem agent's stop threshold: how well P(stop) separates the follower's STOP labels.

`threshold_table(p, stop)` gives, for each threshold T, how many held-out samples "P(stop) >= T"
would stop on and the precision, recall and F1 of those stops against the labels;
`best_threshold` picks the T of the best F1 (recall weighs as much as precision: a state just before
the follower's STOP is labelled a move but lies inside the goal's radius, so the labels understate
the precision of a closed-loop stop). `rank_auc` is the probability that a STOP sample's P(stop)
ranks above a non-STOP one's. `navmem calibrate stop` runs them on a checkpoint (`navmem.train.calibrate`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navmem.errors import NavmemError

THRESHOLDS = tuple(round(0.05 * k, 2) for k in range(1, 20))  # 0.05 .. 0.95


@dataclass(frozen=True)
class ThresholdRow:
    """One threshold's stops against the labels."""

    threshold: float
    stops: int
    precision: float
    recall: float
    f1: float


def _check(p: np.ndarray, stop: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p, stop = np.asarray(p, dtype=np.float64), np.asarray(stop, dtype=bool)
    if p.shape != stop.shape or p.ndim != 1 or len(p) == 0:
        raise NavmemError(f"calibration: expected two equal, non-empty 1-d arrays, got {p.shape} and {stop.shape}")
    if not np.isfinite(p).all() or (p < 0).any() or (p > 1).any():
        raise NavmemError("calibration: P(stop) must be finite probabilities in [0, 1]")
    if not stop.any() or stop.all():
        raise NavmemError("calibration: the labels need both STOP and other samples")
    return p, stop


def threshold_table(p: np.ndarray, stop: np.ndarray, thresholds: tuple[float, ...] = THRESHOLDS) -> list[ThresholdRow]:
    """Stops, precision, recall and F1 of "P(stop) >= T" for each T (module doc)."""
    p, stop = _check(p, stop)
    rows = []
    for t in thresholds:
        pred = p >= t
        tp = int((pred & stop).sum())
        precision = tp / int(pred.sum()) if pred.any() else 0.0
        recall = tp / int(stop.sum())
        f1 = 2 * precision * recall / (precision + recall) if tp else 0.0
        rows.append(ThresholdRow(float(t), int(pred.sum()), precision, recall, f1))
    return rows


def best_threshold(rows: list[ThresholdRow]) -> ThresholdRow:
    """The row of the best F1 (the lowest threshold among equals)."""
    return max(rows, key=lambda r: (r.f1, -r.threshold))


def rank_auc(p: np.ndarray, stop: np.ndarray) -> float:
    """P(a STOP sample's P(stop) > a non-STOP one's), ties counted half (Mann-Whitney U over the pairs)."""
    p, stop = _check(p, stop)
    others = np.sort(p[~stop])
    below = np.searchsorted(others, p[stop], side="left")  # non-STOP samples strictly below each STOP one
    tied = np.searchsorted(others, p[stop], side="right") - below
    return float((below.sum() + 0.5 * tied.sum()) / (len(others) * int(stop.sum())))
