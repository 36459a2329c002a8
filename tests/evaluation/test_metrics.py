"""Metric functions against naive per-query loops on hand-made and random cases."""

from __future__ import annotations

import doctest

import numpy as np
import pytest

from evaluation import metrics as M
from model import ranking


# --- naive references: one query at a time, plain Python -------------------------------
def naive_rank(row, k):
    order = sorted(range(len(row)), key=lambda i: (-row[i], i))
    return order[:k]


def naive_top(ranked, gt, k):
    return float(any(r in gt for r in ranked[:k] if r >= 0))


def naive_iou(a, b):
    inter = sum(1 for x, y in zip(a, b, strict=True) if x and y)
    union = sum(1 for x, y in zip(a, b, strict=True) if x or y)
    return 1.0 if union == 0 else inter / union


def naive_iou_k(ranked, gt, occ, k):
    total = 0.0
    for r in ranked[:k]:
        if r >= 0:
            total += naive_iou(occ[r], occ[gt[0]])
    return total / k


def naive_rq(ranked, gt):
    return sum(1 for pos, g in enumerate(gt) if pos < len(ranked) and ranked[pos] == g) / len(gt)


def naive_rr(ranked, gt):
    for pos, r in enumerate(ranked):
        if r in gt:
            return 1.0 / (pos + 1)
    return 0.0


@pytest.mark.parametrize("module", [M, ranking])
def test_doctests(module):
    failures, attempted = doctest.testmod(module)
    assert failures == 0 and attempted > 0


def test_training_validation_accuracy_is_the_evaluation_metric():
    rng = np.random.default_rng(4)
    scores = rng.random((60, 25))
    gt = [list(rng.choice(25, int(rng.integers(1, 4)), replace=False)) for _ in range(60)]
    padded = np.full((60, 3), -1)
    for q, g in enumerate(gt):
        padded[q, : len(g)] = g
    ranked = M.rank_from_scores(scores, 5)
    acc = ranking.retrieval_accuracy(scores, padded)
    assert acc == {"top1": M.top1(ranked, gt).mean(), "top5": M.top5(ranked, gt).mean()}
    assert 0 < acc["top1"] < acc["top5"] < 1


def test_ties_are_broken_by_lower_index():
    scores = np.array([[0.5, 0.5, 0.5, 0.9], [1.0, 1.0, 0.0, 1.0]])
    assert M.rank_from_scores(scores, 3).tolist() == [[3, 0, 1], [0, 1, 3]]
    # a tie between a GT and a non-GT CAD: the lower index wins rank 1
    r = M.rank_from_scores(np.array([[0.7, 0.7]]), 2)
    assert M.top1(r, [[1]]).tolist() == [0.0]
    assert M.top1(r, [[0]]).tolist() == [1.0]
    assert M.reciprocal_rank(r, [[1]]).tolist() == [0.5]


def test_fewer_than_five_candidates():
    occ = np.array([[1, 1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 1]], bool)
    ranked = M.rank_from_scores(np.array([[0.1, 0.9, 0.3]]), 5)
    assert ranked.shape == (1, 3)  # only 3 CADs exist
    assert M.top5(ranked, [[0]]).tolist() == [1.0]
    iou5 = M.iou_at(ranked, [[0]], M.grid_iou_function(occ), 5)
    # IoUs with CAD 0: CAD1 .5, CAD2 0, CAD0 1, divided by 5 (short lists are not rewarded)
    assert iou5 == pytest.approx([(0.5 + 0 + 1.0) / 5])
    padded = np.array([[1, 2, -1, -1, -1]])
    assert M.iou_at(padded, [[0]], M.grid_iou_function(occ), 5) == pytest.approx([0.1])
    assert M.reciprocal_rank(padded, [[0]]).tolist() == [0.0]


def test_ground_truth_sets_of_one_to_three():
    ranked = np.array([[7, 3, 5, 1, 0], [7, 3, 5, 1, 0], [7, 3, 5, 1, 0]])
    gts = [[3], [7, 5], [7, 3, 5]]
    assert M.top1(ranked, gts).tolist() == [0.0, 1.0, 1.0]
    assert M.ranking_quality(ranked, gts).tolist() == pytest.approx([0.0, 0.5, 1.0])
    assert M.reciprocal_rank(ranked, gts).tolist() == [0.5, 1.0, 1.0]


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("num_cads", [3, 5, 12])
def test_against_naive_random(seed, num_cads):
    rng = np.random.default_rng(seed)
    q = 40
    # coarse scores make ties frequent
    scores = rng.integers(0, 4, size=(q, num_cads)).astype(float)
    k = 10
    ranked = M.rank_from_scores(scores, k)
    gts = [list(rng.choice(num_cads, size=rng.integers(1, 4), replace=False)) for _ in range(q)]
    occ = rng.random((num_cads, 27)) < 0.4
    cad_cat = rng.choice(["a", "b", "c"], size=num_cads)
    qcat = rng.choice(["a", "b", "c"], size=q)
    got = M.per_query_metrics(ranked, gts, qcat, cad_cat, occ)
    for i in range(q):
        ref = naive_rank(scores[i].tolist(), k)
        assert ranked[i].tolist() == ref
        assert got["top1"][i] == naive_top(ref, gts[i], 1)
        assert got["top5"][i] == naive_top(ref, gts[i], 5)
        assert got["cat"][i] == float(cad_cat[ref[0]] == qcat[i])
        assert got["iou1"][i] == pytest.approx(naive_iou_k(ref, gts[i], occ.tolist(), 1))
        assert got["iou5"][i] == pytest.approx(naive_iou_k(ref, gts[i], occ.tolist(), 5))
        assert got["rq"][i] == pytest.approx(naive_rq(ref, gts[i]))
        assert got["mrr"][i] == pytest.approx(naive_rr(ref, gts[i]))
        assert got["recall100"][i] == naive_top(ref, gts[i], 100)
    # invariants: recall never falls as k grows, MRR bounded by top-1 and top-5 rules
    assert (got["top5"] >= got["top1"]).all()
    assert (got["mrr"] >= got["top1"]).all()
    assert ((got["mrr"] >= 0.2) == (got["top5"] == 1)).all()


def test_summary_per_class_and_class_average():
    per_q = {"top1": np.array([1.0, 1.0, 0.0, 0.0]), "mrr": np.array([1.0, 0.5, 0.25, 0.0])}
    s = M.summarize(per_q, ["chair", "chair", "chair", "lamp"])
    assert s["metrics"]["top1"] == 0.5
    assert s["per_class"]["chair"]["top1"] == pytest.approx(2 / 3)
    assert s["per_class"]["lamp"]["count"] == 1
    assert s["class_average"]["top1"] == pytest.approx((2 / 3 + 0) / 2)
    assert s["class_average"]["mrr"] == pytest.approx((1.75 / 3 + 0) / 2)


@pytest.mark.parametrize(
    "retrieved, gt, field",
    [
        (np.array([[0, 0]]), [[0]], "repeats"),
        (np.array([[-1, 0]]), [[0]], "empty slot"),
        (np.array([[0, 1]]), [[]], "1-3"),
        (np.array([[0, 1]]), [[0, 1, 2, 3]], "1-3"),
        (np.array([[0, 1]]), [[0], [1]], "entries"),
        (np.array([0, 1]), [[0]], "(Q, K)"),
    ],
)
def test_bad_input(retrieved, gt, field):
    with pytest.raises(ValueError, match=field.replace("(", r"\(").replace(")", r"\)")):
        M.top1(retrieved, gt)


def test_recall_at_100_counts_rank_100_and_not_rank_101():
    ranked = np.tile(np.arange(150), (3, 1))
    gts = [[99], [100], [149, 0]]  # ranks 100, 101 and (149 ->) 1
    np.testing.assert_array_equal(M.recall_at(ranked, gts, 100), [1.0, 0.0, 1.0])
    np.testing.assert_array_equal(M.recall_at(ranked[:, :50], gts, 100), [0.0, 0.0, 1.0])
