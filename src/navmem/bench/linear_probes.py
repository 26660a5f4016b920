"""Linear probes of a patch-feature grid: per-patch category, "category C is in view", per-patch depth.

How a frozen vision tower is judged before any policy runs on it (`navmem bench probe`). Each probe is
fitted on features of frames from train houses and scored on frames of val_unseen houses:

- **patch category**: multinomial logistic regression (full-batch L-BFGS in float64, L2 `PATCH_L2`)
  on standardised patch features, against the patch's majority pixel category; scored as accuracy.
  The majority-class accuracy (the fit set's most common label, predicted everywhere) is its floor.
- **in view**: one logistic regression per category (jointly, the loss separates) on the frame's
  [mean-pool, max-pool] of patch features, target "the category covers >= 1 % of the frame"; scored
  as ROC AUC (`navmem.policies.hiermem.calibration.rank_auc`) averaged over the categories with at
  least `MIN_FRAMES` positive and `MIN_FRAMES` negative test frames (the "<none>" label excluded).
- **depth**: closed-form ridge on log mean depth (clamped at `DEPTH_FLOOR` m); predicted depth = exp;
  scored as AbsRel, mean |pred - true| / true over the test patches.

Everything a score needs is kept per test frame (`TowerScores`), so `bootstrap` can resample test
*houses* with replacement — frames of one house are correlated, houses are the independent units —
and give 95 % intervals for each tower and for the paired difference of two towers on the same draws.
All fits are deterministic: fixed initial weights, full batch, a seeded subsample of patches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from navmem.errors import NavmemError
from navmem.policies.hiermem.calibration import rank_auc

PATCH_L2 = 1e-4  # weight decay of the patch-category probe (on the mean loss)
PRESENCE_L2 = 1e-3  # of the in-view probe: fewer samples (frames) than the patch probe, more shrinkage
DEPTH_L2 = 1e-3  # ridge strength on the mean squared error
MAX_ITER = 200  # L-BFGS iterations
COVER = 0.01  # a category is "in view" when it covers at least this fraction of the frame
MIN_FRAMES = 5  # positives and negatives a category needs among the test frames to be scored
DEPTH_FLOOR = 0.05  # metres; log depth is taken of max(depth, DEPTH_FLOOR)
METRICS = ("patch_acc", "inview_auc", "depth_absrel")


# ----------------------------------------------------------------------------------- labels
def patch_labels(category: np.ndarray, depth: np.ndarray, patch: int, n_classes: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, H, W) category indices and depths → per-patch majority category (N, P) and mean depth (N, P).

    P = (H // patch) * (W // patch) in row-major patch order, the order of the backbone's grid; a tie
    between categories goes to the lower index.
    """
    n, h, w = category.shape
    hp, wp = h // patch, w // patch

    def blocks(a: np.ndarray) -> np.ndarray:
        a = a[:, : hp * patch, : wp * patch].reshape(n, hp, patch, wp, patch)
        return a.transpose(0, 1, 3, 2, 4).reshape(n * hp * wp, patch * patch)

    cat = blocks(category.astype(np.int64))
    rows = np.arange(cat.shape[0])[:, None] * n_classes
    counts = np.bincount((rows + cat).ravel(), minlength=cat.shape[0] * n_classes).reshape(-1, n_classes)
    labels = counts.argmax(1).reshape(n, hp * wp)
    mean_depth = blocks(depth.astype(np.float64)).mean(1).reshape(n, hp * wp)
    return labels, mean_depth


def coverage(category: np.ndarray, n_classes: int) -> np.ndarray:
    """(N, H, W) category indices → (N, n_classes) fraction of each frame's pixels per category."""
    n = category.shape[0]
    flat = category.reshape(n, -1).astype(np.int64)
    rows = np.arange(n)[:, None] * n_classes
    counts = np.bincount((rows + flat).ravel(), minlength=n * n_classes).reshape(n, n_classes)
    return counts / flat.shape[1]


def pooled(features: np.ndarray) -> np.ndarray:
    """(N, P, C) patch features → (N, 2C) [mean-pool, max-pool], the in-view probe's input."""
    return np.concatenate([features.mean(1), features.max(1)], axis=1)


# ----------------------------------------------------------------------------------- fitting
@dataclass(frozen=True)
class Linear:
    """A fitted affine map on standardised features: (x - mean) / std @ weight + bias."""

    mean: np.ndarray
    std: np.ndarray
    weight: np.ndarray  # (C, K)
    bias: np.ndarray  # (K,)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Scores (N, K) of features (N, C)."""
        return ((np.asarray(x, np.float64) - self.mean) / self.std) @ self.weight + self.bias


def _standardise(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or len(x) == 0 or not np.isfinite(x).all():
        raise NavmemError(f"probe features must be a finite, non-empty (N, C) array, got shape {x.shape}")
    mean = x.mean(0)
    std = x.std(0)
    std = np.where(std > 1e-8, std, 1.0)  # a constant feature carries nothing; leave it at zero
    return (x - mean) / std, mean, std


def _lbfgs(xs: np.ndarray, k: int, loss_fn, l2: float) -> tuple[np.ndarray, np.ndarray]:
    """Minimise loss_fn(logits) + l2/2 |W|^2 over (W, b) from zeros, full batch, float64."""
    x = torch.from_numpy(xs)
    w = torch.zeros(xs.shape[1], k, dtype=torch.float64, requires_grad=True)
    b = torch.zeros(k, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], lr=1.0, max_iter=MAX_ITER, history_size=20, line_search_fn="strong_wolfe",
                            tolerance_grad=1e-9, tolerance_change=1e-12)  # fmt: skip

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = loss_fn(x @ w + b) + 0.5 * l2 * (w * w).sum()
        loss.backward()
        return loss

    opt.step(closure)
    return w.detach().numpy(), b.detach().numpy()


def fit_softmax(x: np.ndarray, y: np.ndarray, n_classes: int, l2: float = PATCH_L2) -> Linear:
    """Multinomial logistic regression of labels y (N,) in 0..n_classes-1 on features x (N, C)."""
    xs, mean, std = _standardise(x)
    target = torch.from_numpy(np.asarray(y, np.int64))
    w, b = _lbfgs(xs, n_classes, lambda z: torch.nn.functional.cross_entropy(z, target), l2)
    return Linear(mean, std, w, b)


def fit_logistic(x: np.ndarray, y: np.ndarray, l2: float = PRESENCE_L2) -> Linear:
    """Independent binary logistic regressions of each column of y (N, K) in {0, 1} on x (N, C)."""
    xs, mean, std = _standardise(x)
    target = torch.from_numpy(np.asarray(y, np.float64))
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    # Summed over the K columns so each column's problem keeps its own scale (mean over N only).
    w, b = _lbfgs(xs, target.shape[1], lambda z: bce(z, target, reduction="sum") / len(xs), l2)
    return Linear(mean, std, w, b)


def fit_ridge(x: np.ndarray, y: np.ndarray, l2: float = DEPTH_L2) -> Linear:
    """Closed-form ridge regression of y (N,) on x (N, C); the bias is not shrunk."""
    xs, mean, std = _standardise(x)
    y = np.asarray(y, np.float64)
    y0 = y.mean()
    gram = xs.T @ xs / len(xs) + l2 * np.eye(xs.shape[1])
    w = np.linalg.solve(gram, xs.T @ (y - y0) / len(xs))
    return Linear(mean, std, w[:, None], np.array([y0]))


def auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """ROC AUC of real-valued scores: `rank_auc` on their ranks scaled to [0, 1] (order and ties kept)."""
    _, inverse = np.unique(np.asarray(scores, np.float64), return_inverse=True)
    top = max(1, int(inverse.max()))
    return rank_auc(inverse.reshape(-1) / top, np.asarray(labels, bool))


# ----------------------------------------------------------------------------------- scoring
@dataclass(frozen=True)
class ProbeSet:
    """Features and labels of a frame set: patch features (N, P, C), labels (N, P), depth (N, P), coverage."""

    features: np.ndarray
    labels: np.ndarray
    depth: np.ndarray
    cover: np.ndarray  # (N, n_classes)
    house: np.ndarray  # (N,) the house each frame comes from


@dataclass(frozen=True)
class TowerScores:
    """Per-test-frame sufficient statistics of the three probes (see `summarise`, `bootstrap`)."""

    house: np.ndarray  # (F,)
    patches: np.ndarray  # (F,) patches scored per frame
    correct: np.ndarray  # (F,) patches classified right
    majority_correct: np.ndarray  # (F,) patches the majority class gets right
    absrel: np.ndarray  # (F,) sum over the frame's patches of |pred - true| / true
    presence_score: np.ndarray  # (F, K) in-view probe scores of the scored categories
    presence: np.ndarray  # (F, K) bool: the category covers >= COVER of the frame
    categories: tuple[int, ...]  # the K scored category indices


def scored_categories(cover: np.ndarray) -> tuple[int, ...]:
    """Categories (index >= 1: "<none>" is not one) in view in >= MIN_FRAMES and out of view in >= MIN_FRAMES frames."""
    inview = (cover >= COVER).sum(0)
    out = len(cover) - inview
    return tuple(int(c) for c in range(1, cover.shape[1]) if inview[c] >= MIN_FRAMES and out[c] >= MIN_FRAMES)


def score_tower(fit: ProbeSet, test: ProbeSet, n_classes: int, max_patches: int, seed: int) -> TowerScores:
    """Fit the three probes on `fit` (patch probes on a seeded subsample of <= max_patches patches) and score `test`."""
    c = fit.features.shape[-1]
    fx, fy, fd = fit.features.reshape(-1, c), fit.labels.reshape(-1), fit.depth.reshape(-1)
    if len(fx) > max_patches:
        keep = np.sort(np.random.default_rng(seed).choice(len(fx), max_patches, replace=False))
        fx, fy, fd = fx[keep], fy[keep], fd[keep]
    tx = test.features.reshape(-1, c)
    n, p = test.labels.shape
    pred = fit_softmax(fx, fy, n_classes)(tx).argmax(1).reshape(n, p)
    majority = int(np.bincount(fy, minlength=n_classes).argmax())
    log_depth = fit_ridge(fx, np.log(np.maximum(fd, DEPTH_FLOOR)))(tx).reshape(n, p)
    true_depth = np.maximum(test.depth, DEPTH_FLOOR)
    cats = scored_categories(test.cover)
    if not cats:
        raise NavmemError(
            f"no category is in view in >= {MIN_FRAMES} and out of view in >= {MIN_FRAMES} of the "
            f"{n} test frames; use more --frames"
        )
    presence_probe = fit_logistic(pooled(fit.features), (fit.cover[:, cats] >= COVER).astype(np.float64))
    return TowerScores(
        house=test.house,
        patches=np.full(n, p),
        correct=(pred == test.labels).sum(1),
        majority_correct=(test.labels == majority).sum(1),
        absrel=(np.abs(np.exp(log_depth) - true_depth) / true_depth).sum(1),
        presence_score=presence_probe(pooled(test.features)),
        presence=test.cover[:, cats] >= COVER,
        categories=cats,
    )


def _mean_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Mean AUC over the columns that hold both classes (NaN when none does)."""
    values = [auc(scores[:, k], labels[:, k]) for k in range(labels.shape[1]) if 0 < labels[:, k].sum() < len(labels)]
    return float(np.mean(values)) if values else float("nan")


def metrics(s: TowerScores, frames: np.ndarray | None = None) -> dict[str, float]:
    """The three probe figures and the majority-class accuracy over `frames` (indices; default all)."""
    idx = np.arange(len(s.house)) if frames is None else frames
    total = s.patches[idx].sum()
    return {
        "patch_acc": float(s.correct[idx].sum() / total),
        "inview_auc": _mean_auc(s.presence_score[idx], s.presence[idx]),
        "depth_absrel": float(s.absrel[idx].sum() / total),
        "majority_acc": float(s.majority_correct[idx].sum() / total),
    }


def house_draws(house: np.ndarray, n_boot: int, seed: int) -> list[np.ndarray]:
    """`n_boot` bootstrap draws of test frames: houses drawn with replacement, each with all its frames."""
    houses = np.unique(house)
    members = [np.flatnonzero(house == h) for h in houses]
    rng = np.random.default_rng(seed)
    return [np.concatenate([members[i] for i in rng.integers(0, len(houses), len(houses))]) for _ in range(n_boot)]


def bootstrap(towers: list[TowerScores], n_boot: int, seed: int) -> tuple[list[dict], dict]:
    """95 % intervals of each tower's figures and of (towers[0] - towers[1]) on the same house draws.

    Returns ([{metric: [lo, hi]} per tower], {metric: [lo, hi]} of the paired difference, or {}).
    """
    draws = house_draws(towers[0].house, n_boot, seed)
    values = [[metrics(t, d) for d in draws] for t in towers]

    def interval(series: list[float]) -> list[float]:
        a = np.asarray(series, np.float64)
        a = a[np.isfinite(a)]
        return [float(np.quantile(a, 0.025)), float(np.quantile(a, 0.975))] if len(a) else [float("nan")] * 2

    per_tower = [{m: interval([v[m] for v in vals]) for m in METRICS} for vals in values]
    diff = {}
    if len(towers) == 2:
        diff = {m: interval([a[m] - b[m] for a, b in zip(values[0], values[1])]) for m in METRICS}
    return per_tower, diff
