"""Runs every retrieval method on the same test split and CAD database and scores it.

Each method returns scores over the whole database (``baselines.base.MethodResult``); the
runner ranks them once with the shared tie rule (``metrics.rank_from_scores``, full ranking,
so MRR is exact), computes the per-query metrics and summarises them overall, per class and
as the class average.
"""

from __future__ import annotations

import importlib
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from evaluation.metrics import per_query_metrics, rank_from_scores, summarize


@dataclass(frozen=True)
class MethodSpec:
    """One row of the tables: how to run it and how to label it.

    name: CLI name.  label: the table label.  supervision: "none", "category",
    "association" (uses scan-CAD ground truth; starred in the tables) or "weak".
    group: "main" (Tables 1/2), "ablation" (Table 3) or "proxy" (appendix Table 7).
    target: "module:function" taking (benchmark, context) -> MethodResult.
    """

    name: str
    label: str
    supervision: str
    group: str
    target: str
    proxy: str = ""  # proxy metric column of the ablation table

    def load(self) -> Callable:
        module, func = self.target.split(":")
        return getattr(importlib.import_module(module), func)


_B = "evaluation.baselines."
METHODS: dict[str, MethodSpec] = {
    m.name: m
    for m in (
        MethodSpec("random", "Random", "none", "main", _B + "random_retrieval:score"),
        MethodSpec("d2", "D2 shape distribution", "none", "main", _B + "d2:score"),
        MethodSpec("cnn_class", "3D CNN (class.)*", "category", "main", _B + "classification:score"),
        MethodSpec(
            "supervised_triplet", "JointEmbedding-like (supervised triplet)*", "association", "main",
            _B + "supervised_triplet:score",
        ),
        MethodSpec("ours", "Ours, learned embedding", "weak", "main", _B + "learned:score", "combined"),
        MethodSpec("ours_h4", "Ours, 4 headings", "weak", "main", _B + "rerank:score_h4", "combined"),
        MethodSpec("ours_rerank", "Ours + re-rank", "weak", "main", _B + "rerank:score_rerank",
                   "combined"),
        MethodSpec("ours_rerank_h4", "Ours + re-rank, 4 headings (served default)", "weak", "main",
                   _B + "rerank:score_rerank_h4", "combined"),
        MethodSpec("triplet_proxy", "Triplet loss", "weak", "ablation", _B + "weak:score_triplet", "combined"),
        MethodSpec("embedding_mse", "Embedding MSE", "weak", "ablation", _B + "weak:score_mse", "combined"),
        MethodSpec("topk1", "Top-K training (k=1)", "weak", "ablation", _B + "weak:score_topk1", "combined"),
        MethodSpec("topk5_geo", "Top-K training (k=5)", "weak", "ablation", _B + "weak:score_topk5_geo", "geometric"),
        MethodSpec(
            "topk5_percep", "Top-K training (k=5)", "weak", "ablation", _B + "weak:score_topk5_percep",
            "perceptual",
        ),
        MethodSpec("topk5", "Top-K training (k=5)", "weak", "ablation", _B + "weak:score_topk5", "combined"),
        MethodSpec("proxy_geo", "Proxy brute force", "none", "proxy", _B + "proxy_retrieval:score_geo", "geometric"),
        MethodSpec(
            "proxy_percep", "Proxy brute force", "none", "proxy", _B + "proxy_retrieval:score_percep",
            "perceptual",
        ),
        MethodSpec(
            "proxy_combined", "Proxy brute force", "none", "proxy", _B + "proxy_retrieval:score_combined",
            "combined",
        ),
    )
}
DEFAULT_METHODS: tuple[str, ...] = tuple(METHODS)


def resolve_methods(names: list[str] | None, has_checkpoint: bool) -> list[str]:
    """Returns the method names to run, validated; ``ours`` needs a checkpoint.

    Without ``names``: every method (``ours`` only when a checkpoint is given).
    """
    if not names:
        return [n for n in DEFAULT_METHODS if has_checkpoint or not n.startswith("ours")]
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        raise ValueError(f"`--methods`: unknown {unknown}; known: {list(METHODS)}")
    needing = [n for n in names if n.startswith("ours")]
    if needing and not has_checkpoint:
        raise ValueError(f"`--methods` includes {needing}: each needs `--checkpoint`")
    return list(dict.fromkeys(names))


def evaluate_scores(benchmark, scores: np.ndarray) -> tuple[dict, np.ndarray]:
    """Returns (summary, (Q, 5) top-5 CAD rows) of a (Q, C) score matrix on the benchmark."""
    scores = np.asarray(scores, dtype=np.float32)
    if scores.shape != (benchmark.num_queries, benchmark.num_cads):
        raise ValueError(
            f"scores must be (Q={benchmark.num_queries}, C={benchmark.num_cads}), got {scores.shape}"
        )
    if not np.isfinite(scores).all():
        raise ValueError("scores contain non-finite values")
    ranked = rank_from_scores(scores)  # (Q, C): full ranking
    per_q = per_query_metrics(
        ranked, benchmark.ground_truth, benchmark.query_categories, benchmark.cad_categories,
        benchmark.cad_occupancy,
    )
    return summarize(per_q, benchmark.query_categories), ranked[:, :5]


def run(benchmark, names: list[str], context, log=None) -> dict[str, dict]:
    """Returns {method: {label, supervision, group, metrics, per_class, class_average, ...}}.

    ``top5`` (Q, 5) CAD rows of each method are kept under the key ``"_top5"`` (not written
    to JSON) for the figures.
    """
    log = log or (lambda msg: print(msg, file=sys.stderr))
    out: dict[str, dict] = {}
    for name in names:
        spec = METHODS[name]
        t0 = time.perf_counter()
        result = spec.load()(benchmark, context)
        summary, top5 = evaluate_scores(benchmark, result.scores)
        out[name] = {
            "label": spec.label,
            "supervision": spec.supervision,
            "group": spec.group,
            "proxy": spec.proxy,
            **summary,
            "seconds_per_query": result.seconds_per_query,
            "train_seconds": result.train_seconds,
            "wall_seconds": time.perf_counter() - t0,
            "notes": result.notes,
            "_top5": top5,
        }
        m = summary["metrics"]
        log(
            f"{name:>20}: top1 {m['top1']:.3f} top5 {m['top5']:.3f} cat {m['cat']:.3f} "
            f"iou1 {m['iou1']:.3f} iou5 {m['iou5']:.3f} rq {m['rq']:.3f} mrr {m['mrr']:.3f} "
            f"({result.seconds_per_query * 1e3:.2f} ms/query, {time.perf_counter() - t0:.0f} s)"
        )
    return out
