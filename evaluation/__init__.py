"""Evaluation: the paper's metrics, baselines, the runner and its reports.

Public surface (each module stays importable on its own; heavy libraries load lazily):

- ``evaluation.metrics``: ``rank_from_scores``, ``top1``, ``top5``, ``category_accuracy``,
  ``iou_at``, ``ranking_quality``, ``reciprocal_rank``, ``per_query_metrics``, ``summarize``.
- ``evaluation.benchmark``: ``check_inputs`` (cheap validation), ``load_benchmark``,
  ``read_ground_truth`` (the only reader of scan-CAD associations here).
- ``evaluation.runner``: ``METHODS`` (name -> MethodSpec), ``run``, ``evaluate_scores``.
- ``evaluation.baselines``: one module per method (random, d2, classification,
  supervised_triplet, weak, proxy_retrieval, learned).
- ``evaluation.report``: JSON document and markdown tables; ``evaluation.figures``: PNGs.
- ``evaluation.realcheck``: the real ScanNet scene0000_00 check (`cadret evaluate-real`).
"""

from evaluation.metrics import (
    METRIC_KEYS,
    category_accuracy,
    iou_at,
    per_query_metrics,
    rank_from_scores,
    ranking_quality,
    reciprocal_rank,
    summarize,
    top1,
    top5,
)

__all__ = [
    "METRIC_KEYS",
    "category_accuracy",
    "iou_at",
    "per_query_metrics",
    "rank_from_scores",
    "ranking_quality",
    "reciprocal_rank",
    "summarize",
    "top1",
    "top5",
]
