"""The linear probes of `navmem bench probe` against independent computations on synthetic cases."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from navmem.bench.linear_probes import (
    COVER,
    ProbeSet,
    auc,
    bootstrap,
    coverage,
    fit_ridge,
    fit_softmax,
    house_draws,
    metrics,
    patch_labels,
    score_tower,
)


def test_patch_labels_are_the_majority_and_mean_of_each_patch() -> None:
    rng = np.random.default_rng(0)
    cat = rng.integers(0, 4, (3, 8, 12)).astype(np.uint8)
    depth = rng.uniform(0.5, 5.0, (3, 8, 12)).astype(np.float32)
    labels, mean_depth = patch_labels(cat, depth, 4, 6)
    assert labels.shape == mean_depth.shape == (3, 6)
    for n, i, j in itertools.product(range(3), range(2), range(3)):
        block = cat[n, 4 * i : 4 * i + 4, 4 * j : 4 * j + 4].ravel()
        counts = np.bincount(block, minlength=6)
        assert labels[n, 3 * i + j] == int(np.flatnonzero(counts == counts.max())[0])  # ties: lowest index
        assert mean_depth[n, 3 * i + j] == pytest.approx(depth[n, 4 * i : 4 * i + 4, 4 * j : 4 * j + 4].mean())


def test_coverage_counts_pixels() -> None:
    cat = np.zeros((2, 10, 10), np.uint8)
    cat[0, :5] = 3
    cat[1, 0, 0] = 2
    cov = coverage(cat, 5)
    assert cov[0].tolist() == [0.5, 0, 0, 0.5, 0] and cov[1].tolist() == [0.99, 0, 0.01, 0, 0]


def test_auc_equals_a_brute_force_pair_count() -> None:
    rng = np.random.default_rng(1)
    scores = np.round(rng.normal(size=60), 1) * 7.5  # unbounded, with ties
    labels = rng.random(60) < 0.3
    pos, neg = scores[labels], scores[~labels]
    brute = sum(1.0 if p > q else 0.5 if p == q else 0.0 for p in pos for q in neg) / (len(pos) * len(neg))
    assert auc(scores, labels) == pytest.approx(brute, abs=1e-12)


def test_ridge_matches_least_squares_when_unshrunk() -> None:
    rng = np.random.default_rng(2)
    x = rng.normal(size=(200, 5)) * [1, 10, 0.1, 3, 1] + 4
    y = x @ [0.5, -0.2, 3.0, 0.0, 1.0] + 2 + 0.01 * rng.normal(size=200)
    a = np.c_[x, np.ones(200)]
    expected = a @ np.linalg.lstsq(a, y, rcond=None)[0]
    assert np.allclose(fit_ridge(x, y, l2=0.0)(x)[:, 0], expected, atol=1e-8)


def test_softmax_separates_separable_labels_deterministically() -> None:
    rng = np.random.default_rng(3)
    y = rng.integers(0, 5, 300)
    x = np.eye(5)[y] + 0.05 * rng.normal(size=(300, 5))
    probe = fit_softmax(x, y, 7)
    assert (probe(x).argmax(1) == y).all()
    assert np.array_equal(probe.weight, fit_softmax(x, y, 7).weight)


def _one_hot_set(seed: int, n: int = 40, p: int = 16, k: int = 6) -> ProbeSet:
    """Patch features one-hot of the patch label; depth a function of the label; cover by patch counts."""
    rng = np.random.default_rng(seed)
    labels = rng.choice(np.arange(1, k), size=(n, p), p=[0.5, 0.2, 0.15, 0.1, 0.05])
    features = np.eye(k, dtype=np.float32)[labels]
    depth = np.array([1.0, 0.5, 1.5, 2.5, 4.0, 8.0])[labels]
    cover = np.stack([np.bincount(row, minlength=k) / p for row in labels])  # every present label >= 1/16
    return ProbeSet(features, labels, depth, cover, np.repeat(np.arange(n // 4), 4))


def test_one_hot_features_are_probed_perfectly() -> None:
    fit, test = _one_hot_set(4), _one_hot_set(5)
    scores = score_tower(fit, test, 6, max_patches=10_000, seed=0)
    m = metrics(scores)
    assert m["patch_acc"] == 1.0 and m["inview_auc"] == 1.0
    assert m["depth_absrel"] < 1e-2
    # the majority class is label 1 in the fit set: its accuracy is its share of the test patches
    assert m["majority_acc"] == pytest.approx((test.labels == 1).mean())
    # scored categories: in view in >= 5 and out of view in >= 5 of the 40 test frames
    inview = (test.cover >= COVER).sum(0)
    assert scores.categories == tuple(c for c in range(1, 6) if 5 <= inview[c] <= 35)


def test_bootstrap_draws_whole_houses_and_pairs_towers() -> None:
    fit, test = _one_hot_set(4), _one_hot_set(5)
    noisy = ProbeSet(test.features + np.random.default_rng(6).normal(0, 0.7, test.features.shape).astype(np.float32),
                     test.labels, test.depth, test.cover, test.house)
    a = score_tower(fit, test, 6, 10_000, 0)
    b = score_tower(fit, noisy, 6, 10_000, 0)
    draws = house_draws(a.house, 30, seed=1)
    assert all(len(d) == len(a.house) and all((a.house[d] == h).sum() % 4 == 0 for h in set(a.house)) for d in draws)
    assert all(np.array_equal(x, y) for x, y in zip(draws, house_draws(a.house, 30, seed=1)))
    per, diff = bootstrap([a, b], 30, seed=1)
    assert per[0]["patch_acc"] == [1.0, 1.0] and per[0]["inview_auc"] == [1.0, 1.0]
    lo, hi = per[1]["patch_acc"]
    assert lo <= metrics(b)["patch_acc"] <= hi < 1.0
    assert diff["patch_acc"] == pytest.approx([1.0 - hi, 1.0 - lo])
    assert bootstrap([b, b], 10, seed=2)[1] == {m: [0.0, 0.0] for m in ("patch_acc", "inview_auc", "depth_absrel")}
