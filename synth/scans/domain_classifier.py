"""The domain classifier of the sim-to-real report: how well can real crops be told from simulated ones?

A logistic regression on the 32^3 occupancy grids average-pooled to 8^3 (512 features,
standardised on the training fold), L2-regularised, fitted by Newton's method with the two
classes weighted equally; scored by the ROC AUC on held-out folds of a seeded, stratified,
repeated k-fold split. AUC 0.5: the classifier cannot tell the two sets apart; 1.0: it always can.

Pooling keeps the feature count near the sample count of one real scene (tens of crops): a
linear model on 32,768 raw voxels would separate any two small sets on the training folds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

POOL = 4  # 32^3 -> 8^3
RIDGE = 1.0  # L2 weight on the mean weighted log-loss (standardised features)


def pooled_features(grids: np.ndarray, pool: int = POOL) -> np.ndarray:
    """Returns (N, (R / pool)^3) float64: the occupied share of each pool^3 block of (N, R, R, R) grids."""
    g = np.asarray(grids, dtype=np.float64)
    if g.ndim != 4 or len(set(g.shape[1:])) != 1 or g.shape[1] % pool:
        raise ValueError(f"`grids` must be (N, R, R, R) with R divisible by {pool}, got {g.shape}")
    n, r = g.shape[0], g.shape[1] // pool
    return g.reshape(n, r, pool, r, pool, r, pool).mean(axis=(2, 4, 6)).reshape(n, -1)


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Returns the ROC AUC of `scores` for binary `labels` (Mann-Whitney, ties counted half)."""
    s, y = np.asarray(scores, float), np.asarray(labels, bool)
    pos, neg = int(y.sum()), int((~y).sum())
    if pos == 0 or neg == 0:
        raise ValueError("`labels` must hold both classes")
    _, inverse, counts = np.unique(s, return_inverse=True, return_counts=True)
    ranks = (np.cumsum(counts) - (counts - 1) / 2.0)[inverse]  # 1-based, ties get their mean rank
    return float((ranks[y].sum() - pos * (pos + 1) / 2) / (pos * neg))


def fit_logistic(x: np.ndarray, y: np.ndarray, ridge: float = RIDGE, steps: int = 30) -> tuple[np.ndarray, float]:
    """Returns (w, b) of P(y=1) = sigmoid(x w + b): class-balanced weighted log-loss + ridge/2 ||w||^2, Newton."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    n, d = x.shape
    pos = y.sum()
    sw = np.where(y > 0, 0.5 / max(pos, 1), 0.5 / max(n - pos, 1))  # each class weighs 1/2
    xa = np.hstack([x, np.ones((n, 1))])
    theta = np.zeros(d + 1)
    reg = np.full(d + 1, ridge)
    reg[-1] = 1e-8  # the bias is not shrunk
    for _ in range(steps):
        p = 1.0 / (1.0 + np.exp(-np.clip(xa @ theta, -30, 30)))
        grad = xa.T @ (sw * (p - y)) + reg * theta
        hess = (xa * (sw * p * (1 - p))[:, None]).T @ xa + np.diag(reg)
        step = np.linalg.solve(hess, grad)
        theta -= step
        if np.abs(step).max() < 1e-8:
            break
    return theta[:-1], float(theta[-1])


@dataclass(frozen=True)
class DomainAUC:
    """Held-out AUC per fold, their mean and std, and the sizes of the two sets."""

    folds: tuple[float, ...]
    a_count: int
    b_count: int
    k: int
    repeats: int
    seed: int

    @property
    def mean(self) -> float:
        return float(np.mean(self.folds))

    @property
    def std(self) -> float:
        return float(np.std(self.folds))

    def to_dict(self) -> dict:
        return {"mean": self.mean, "std": self.std, "folds": list(self.folds), "a_count": self.a_count,
                "b_count": self.b_count, "k": self.k, "repeats": self.repeats, "seed": self.seed,
                "classifier": f"logistic regression on {POOL}x-pooled occupancy, ridge {RIDGE}"}


def stratified_folds(labels: np.ndarray, k: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Returns k index arrays (test folds) with each class dealt round-robin after a shuffle."""
    labels = np.asarray(labels, bool)
    folds: list[list[int]] = [[] for _ in range(k)]
    for cls in (True, False):
        idx = rng.permutation(np.flatnonzero(labels == cls))
        for j, i in enumerate(idx):
            folds[j % k].append(int(i))
    return [np.sort(np.array(f, dtype=np.int64)) for f in folds]


def domain_auc(a_grids: np.ndarray, b_grids: np.ndarray, k: int = 5, repeats: int = 4, seed: int = 0,
               ridge: float = RIDGE) -> DomainAUC:
    """Returns the cross-validated AUC of telling grids `a` (label 1) from grids `b` (label 0).

    k folds (stratified, so each test fold holds both classes), repeated with seeds
    SeedSequence([seed, repeat]); k is lowered to the smaller class's count when that is below k.
    """
    xa, xb = pooled_features(a_grids), pooled_features(b_grids)
    x = np.vstack([xa, xb])
    y = np.concatenate([np.ones(len(xa), bool), np.zeros(len(xb), bool)])
    k = int(min(k, len(xa), len(xb)))
    if k < 2:
        raise ValueError(f"need >= 2 grids on each side, got {len(xa)} and {len(xb)}")
    aucs = []
    for rep in range(repeats):
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), rep]))
        for test in stratified_folds(y, k, rng):
            train = np.setdiff1d(np.arange(len(y)), test)
            mu, sd = x[train].mean(axis=0), x[train].std(axis=0) + 1e-6
            xs = (x[train] - mu) / sd
            # the ridge solution lies in the training rows' span (representer theorem): fit there, exactly
            lam, u = np.linalg.eigh(xs @ xs.T)  # the n x n Gram matrix: cheaper than an SVD of (n, d)
            keep = lam > 1e-10 * lam.max()
            basis = xs.T @ (u[:, keep] / np.sqrt(lam[keep]))  # (d, r) orthonormal, r <= training count
            beta, b = fit_logistic(xs @ basis, y[train], ridge=ridge)
            aucs.append(roc_auc((x[test] - mu) / sd @ basis @ beta + b, y[test]))
    return DomainAUC(tuple(aucs), len(xa), len(xb), k, repeats, int(seed))
