"""Retrieval metrics of the paper (METHOD.md section 6) as pure numpy functions.

Conventions shared by every function here:

- ``retrieved``: ``(Q, K)`` integer array, for each of Q queries the CAD indices (rows of the
  CAD database) ranked best first. ``-1`` marks an empty slot (a database with fewer than K
  candidates, e.g. after a category filter); empty slots may only trail real ones, and a CAD
  index may appear at most once per row.
- ``ground_truth``: a sequence of Q sequences, each the 1-3 ground-truth CAD indices of the
  query, ranked best first (``ground_truth[q][0]`` is the annotated top match).
- Ranks are 1-based in the definitions below.

Definitions (choices where the paper is silent are marked *):

- ``top1``: the rank-1 retrieval is in the ground-truth set.
- ``top5``: some ground-truth CAD is among the first ``min(5, K)`` retrievals.
- ``cat``: the rank-1 retrieval has the query's category.
- ``iou1``: occupancy IoU of the rank-1 retrieval with the top ground-truth CAD
  ``ground_truth[q][0]`` (32^3 grids in the shared box normalisation).
- ``iou5``: mean of that IoU over the first ``min(5, K)`` retrievals; * empty slots count as
  IoU 0, so a list shorter than 5 is not rewarded for being short.
- ``rq`` (ranking quality): * for ground truth ``g_1..g_m`` (m <= 3), the share of the m
  ranked positions r with ``retrieved[q, r-1] == g_r`` (the r-th ground-truth CAD retrieved at
  exactly rank r); averaged over queries.
- ``recall100``: some ground-truth CAD is among the first ``min(100, K)`` retrievals (issue #19:
  the candidate set a re-ranker reads).
- ``mrr``: * 1 / (rank of the first retrieval that is in the ground-truth set), 0 when no
  ground-truth CAD is in the list (pass the full ranking of the database for the exact value).

Ties in scores are broken by :func:`rank_from_scores` (stable: the lower CAD index wins), so a
ranking, and hence every metric, is a deterministic function of the scores.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

# one ranking and hit rule for training validation and evaluation; model/ may not import evaluation/
from model.ranking import rank_from_scores as rank_from_scores  # re-exported: part of this surface
from model.ranking import ranked_hits

METRIC_KEYS: tuple[str, ...] = ("top1", "top5", "cat", "iou1", "iou5", "rq", "mrr", "recall100")

EMPTY = -1  # marks an empty slot in a ranked list


def _check(retrieved: np.ndarray, ground_truth: Sequence[Sequence[int]]) -> np.ndarray:
    retrieved = np.asarray(retrieved)
    if retrieved.ndim != 2 or not np.issubdtype(retrieved.dtype, np.integer):
        raise ValueError(f"`retrieved` must be a (Q, K) integer array, got {retrieved.dtype} {retrieved.shape}")
    if retrieved.shape[1] < 1:
        raise ValueError("`retrieved` must hold at least one column")
    if len(ground_truth) != retrieved.shape[0]:
        raise ValueError(
            f"`ground_truth` has {len(ground_truth)} entries for {retrieved.shape[0]} queries"
        )
    for q, gt in enumerate(ground_truth):
        if not 1 <= len(gt) <= 3:
            raise ValueError(f"`ground_truth[{q}]` must hold 1-3 CAD indices, got {len(gt)}")
        if len(set(int(g) for g in gt)) != len(gt) or min(int(g) for g in gt) < 0:
            raise ValueError(f"`ground_truth[{q}]` must hold distinct non-negative indices, got {list(gt)}")
    if (retrieved < EMPTY).any():
        raise ValueError("`retrieved` holds an index below -1")
    empty = retrieved == EMPTY
    # an empty slot followed by a real one would make ranks ambiguous
    if (empty[:, :-1] & ~empty[:, 1:]).any():
        raise ValueError("`retrieved` has an empty slot (-1) before a real retrieval")
    srt = np.sort(retrieved, axis=1)
    if ((srt[:, 1:] == srt[:, :-1]) & (srt[:, 1:] != EMPTY)).any():
        raise ValueError("`retrieved` repeats a CAD index within a row")
    return retrieved


def _gt_matrix(ground_truth: Sequence[Sequence[int]]) -> np.ndarray:
    """(Q, 3) int64 ground truth padded with -2 (never equal to a retrieval or an empty slot)."""
    out = np.full((len(ground_truth), 3), -2, dtype=np.int64)
    for q, gt in enumerate(ground_truth):
        out[q, : len(gt)] = np.asarray(gt, dtype=np.int64)
    return out


def top1(retrieved: np.ndarray, ground_truth: Sequence[Sequence[int]]) -> np.ndarray:
    """Returns (Q,) float: 1 where the rank-1 retrieval is a ground-truth CAD.

    >>> top1(np.array([[3, 1], [2, 0]]), [[1, 3], [0]])
    array([1., 0.])
    """
    retrieved = _check(retrieved, ground_truth)
    return ranked_hits(retrieved[:, :1], _gt_matrix(ground_truth))[:, 0].astype(np.float64)


def top5(retrieved: np.ndarray, ground_truth: Sequence[Sequence[int]]) -> np.ndarray:
    """Returns (Q,) float: 1 where a ground-truth CAD is among the first min(5, K) retrievals.

    >>> top5(np.array([[9, 8, 7, 6, 5, 4], [2, 0, -1, -1, -1, -1]]), [[4], [0]])
    array([0., 1.])
    """
    retrieved = _check(retrieved, ground_truth)
    return ranked_hits(retrieved[:, :5], _gt_matrix(ground_truth)).any(axis=1).astype(np.float64)


def recall_at(retrieved: np.ndarray, ground_truth: Sequence[Sequence[int]], k: int = 100) -> np.ndarray:
    """Returns (Q,) float: 1 where a ground-truth CAD is among the first min(k, K) retrievals.

    >>> recall_at(np.array([[9, 8, 7], [2, 0, 1]]), [[7], [5]], k=3)
    array([1., 0.])
    """
    retrieved = _check(retrieved, ground_truth)
    return ranked_hits(retrieved[:, :k], _gt_matrix(ground_truth)).any(axis=1).astype(np.float64)


def category_accuracy(
    retrieved: np.ndarray, query_categories: Sequence[str], cad_categories: Sequence[str]
) -> np.ndarray:
    """Returns (Q,) float: 1 where the rank-1 retrieval has the query's category.

    Args:
        retrieved: (Q, K) ranked CAD indices.
        query_categories: (Q,) category (synset) of each query.
        cad_categories: (C,) category (synset) of each CAD.

    >>> category_accuracy(np.array([[0], [1]]), ["chair", "chair"], ["chair", "table"])
    array([1., 0.])
    """
    retrieved = np.asarray(retrieved)
    if retrieved.ndim != 2 or len(query_categories) != retrieved.shape[0]:
        raise ValueError("`query_categories` must hold one category per row of `retrieved`")
    cad_cat = np.asarray(cad_categories, dtype=object)
    first = retrieved[:, 0]
    if (first >= len(cad_cat)).any():
        raise ValueError("`retrieved` holds an index beyond `cad_categories`")
    out = np.zeros(len(first), dtype=np.float64)
    ok = first >= 0
    out[ok] = cad_cat[first[ok]] == np.asarray(query_categories, dtype=object)[ok]
    return out


def occupancy_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Returns (N,) float IoU of paired binary grids; two empty grids have IoU 1.

    Args:
        a, b: (N, ...) bool occupancy, any trailing grid shape (e.g. (N, 32, 32, 32)).

    >>> occupancy_iou(np.array([[1, 1, 0, 0]], bool), np.array([[0, 1, 1, 0]], bool))
    array([0.33333333])
    """
    a = np.asarray(a, dtype=bool).reshape(len(a), -1)
    b = np.asarray(b, dtype=bool).reshape(len(b), -1)
    if a.shape != b.shape:
        raise ValueError(f"grids must match in shape, got {a.shape} and {b.shape}")
    inter = (a & b).sum(axis=1)
    union = (a | b).sum(axis=1)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def grid_iou_function(cad_occupancy: np.ndarray) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Returns iou(i, j) -> (N,) IoU of CAD rows i and j (int arrays, N,) of a CAD database.

    Args:
        cad_occupancy: (C, R, R, R) or (C, R^3) bool occupancy of the database.
    """
    flat = np.asarray(cad_occupancy, dtype=bool).reshape(len(cad_occupancy), -1)

    def iou(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        return occupancy_iou(flat[np.asarray(i)], flat[np.asarray(j)])

    return iou


def iou_at(
    retrieved: np.ndarray,
    ground_truth: Sequence[Sequence[int]],
    iou: Callable[[np.ndarray, np.ndarray], np.ndarray],
    k: int,
) -> np.ndarray:
    """Returns (Q,) mean IoU of the first k retrievals with the top ground-truth CAD.

    Empty slots (-1) and slots beyond the list's length count as IoU 0 (the mean always
    divides by k). ``iou(i, j)`` maps two (N,) CAD index arrays to (N,) IoUs; see
    :func:`grid_iou_function`.

    >>> occ = np.array([[1, 1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 1]], bool)
    >>> iou_at(np.array([[1, 2]]), [[0]], grid_iou_function(occ), k=2)
    array([0.25])
    """
    retrieved = _check(retrieved, ground_truth)
    if k < 1:
        raise ValueError(f"`k` must be >= 1, got {k}")
    head = retrieved[:, :k]
    best = np.array([int(gt[0]) for gt in ground_truth], dtype=np.int64)
    vals = np.zeros(head.shape, dtype=np.float64)
    q_idx, r_idx = np.nonzero(head != EMPTY)
    if len(q_idx):
        vals[q_idx, r_idx] = iou(head[q_idx, r_idx], best[q_idx])
    return vals.sum(axis=1) / k


def ranking_quality(retrieved: np.ndarray, ground_truth: Sequence[Sequence[int]]) -> np.ndarray:
    """Returns (Q,) share of ranked ground-truth positions retrieved at exactly their rank.

    >>> ranking_quality(np.array([[5, 7, 6], [5, 6, 7]]), [[5, 6, 7], [5, 6, 7]])
    array([0.33333333, 1.        ])
    """
    retrieved = _check(retrieved, ground_truth)
    out = np.zeros(len(ground_truth), dtype=np.float64)
    k = retrieved.shape[1]
    for q, gt in enumerate(ground_truth):
        m = len(gt)
        hits = sum(1 for r in range(min(m, k)) if retrieved[q, r] == int(gt[r]))
        out[q] = hits / m
    return out


def reciprocal_rank(retrieved: np.ndarray, ground_truth: Sequence[Sequence[int]]) -> np.ndarray:
    """Returns (Q,) 1 / rank of the first ground-truth CAD in the list, 0 when absent.

    >>> reciprocal_rank(np.array([[4, 2, 0], [1, 2, 3]]), [[0, 2], [9]])
    array([0.5, 0. ])
    """
    retrieved = _check(retrieved, ground_truth)
    hits = ranked_hits(retrieved, _gt_matrix(ground_truth))  # (Q, K)
    first = np.argmax(hits, axis=1)
    found = hits.any(axis=1)
    return np.where(found, 1.0 / (first + 1), 0.0)


def per_query_metrics(
    retrieved: np.ndarray,
    ground_truth: Sequence[Sequence[int]],
    query_categories: Sequence[str],
    cad_categories: Sequence[str],
    cad_occupancy: np.ndarray,
) -> dict[str, np.ndarray]:
    """Returns {metric key: (Q,) float} for all of METRIC_KEYS.

    Args:
        retrieved: (Q, K) ranked CAD indices (K >= 5 recommended; the full ranking gives exact MRR).
        ground_truth: Q lists of 1-3 ranked ground-truth CAD indices.
        query_categories: (Q,) query categories.
        cad_categories: (C,) CAD categories.
        cad_occupancy: (C, R, R, R) bool CAD grids, for the IoU metrics.
    """
    iou = grid_iou_function(cad_occupancy)
    return {
        "top1": top1(retrieved, ground_truth),
        "top5": top5(retrieved, ground_truth),
        "cat": category_accuracy(retrieved, query_categories, cad_categories),
        "iou1": iou_at(retrieved, ground_truth, iou, k=1),
        "iou5": iou_at(retrieved, ground_truth, iou, k=5),
        "rq": ranking_quality(retrieved, ground_truth),
        "mrr": reciprocal_rank(retrieved, ground_truth),
        "recall100": recall_at(retrieved, ground_truth, 100),
    }


def summarize(
    per_query: Mapping[str, np.ndarray], query_categories: Sequence[str]
) -> dict[str, object]:
    """Returns the mean over queries, per-class means and the (unweighted) class average.

    Args:
        per_query: {metric key: (Q,) values}, as from :func:`per_query_metrics`.
        query_categories: (Q,) class of each query (per-class tables group by it).

    Returns:
        {"metrics": {key: float}, "per_class": {class: {key: float, "count": int}},
         "class_average": {key: float}, "count": Q}

    >>> s = summarize({"top1": np.array([1.0, 0.0, 0.0])}, ["a", "b", "b"])
    >>> s["metrics"]["top1"], s["class_average"]["top1"], s["per_class"]["b"]["count"]
    (0.3333333333333333, 0.5, 2)
    """
    cats = np.asarray(query_categories, dtype=object)
    n = len(cats)
    for key, vals in per_query.items():
        if len(vals) != n:
            raise ValueError(f"per-query `{key}` has {len(vals)} values for {n} queries")
    if n == 0:
        raise ValueError("no queries to summarize")
    metrics = {key: float(np.mean(vals)) for key, vals in per_query.items()}
    per_class: dict[str, dict[str, float]] = {}
    for c in sorted(set(cats.tolist())):
        sel = cats == c
        row: dict[str, float] = {key: float(np.mean(np.asarray(v)[sel])) for key, v in per_query.items()}
        row["count"] = int(sel.sum())
        per_class[str(c)] = row
    class_average = {
        key: float(np.mean([row[key] for row in per_class.values()])) for key in per_query
    }
    return {"metrics": metrics, "per_class": per_class, "class_average": class_average, "count": n}
