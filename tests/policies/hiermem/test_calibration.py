"""The stop-threshold calibration against brute-force counts over every pair and every sample."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from navmem.errors import NavmemError
from navmem.policies.hiermem.calibration import best_threshold, rank_auc, threshold_table


def _samples(seed: int = 0, n: int = 300):
    rng = np.random.default_rng(seed)
    stop = rng.random(n) < 0.1
    # STOP samples score higher on average; rounding makes ties
    p = np.clip(np.round(rng.normal(0.15 + 0.2 * stop, 0.1), 2), 0.0, 1.0)
    return p, stop


def test_auc_is_the_share_of_stop_non_stop_pairs_ranked_right_ties_half():
    p, stop = _samples()
    pairs = [(a, b) for a, b in itertools.product(p[stop], p[~stop])]
    expected = sum(1.0 if a > b else 0.5 if a == b else 0.0 for a, b in pairs) / len(pairs)
    assert rank_auc(p, stop) == pytest.approx(expected, abs=1e-12)
    assert rank_auc(np.array([0.9, 0.1]), np.array([True, False])) == 1.0
    assert rank_auc(np.array([0.1, 0.9]), np.array([True, False])) == 0.0


def test_threshold_rows_count_stops_and_the_best_f1_is_picked():
    p, stop = _samples(1)
    rows = threshold_table(p, stop, (0.1, 0.2, 0.3, 0.9))
    for r in rows:
        pred = [q >= r.threshold for q in p]
        tp = sum(1 for q, s in zip(pred, stop) if q and s)
        assert r.stops == sum(pred)
        assert r.precision == pytest.approx(tp / sum(pred) if sum(pred) else 0.0)
        assert r.recall == pytest.approx(tp / stop.sum())
    best = best_threshold(rows)
    assert best.f1 == max(r.f1 for r in rows) and best.f1 > 0
    assert rows[-1].stops == int((p >= 0.9).sum())


@pytest.mark.parametrize("case", ["lengths", "nan", "one-label"])
def test_bad_inputs_are_refused(case):
    p, stop = _samples(2, 20)
    if case == "lengths":
        args = (p[:-1], stop)
    elif case == "nan":
        args = (np.where(stop, np.nan, p), stop)
    else:
        args = (p, np.zeros_like(stop))
    with pytest.raises(NavmemError, match="calibration"):
        threshold_table(*args)
