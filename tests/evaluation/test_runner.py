"""The runner on a tiny benchmark: every method scores, sane methods beat random."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evaluation.baselines.base import Context
from evaluation.benchmark import check_inputs, load_benchmark
from evaluation.report import build_document, markdown
from evaluation.runner import evaluate_scores, run


@pytest.fixture(scope="module")
def bench(tiny_benchmark, tmp_path_factory):
    cads, scans = tiny_benchmark
    cache = tmp_path_factory.mktemp("cache")
    return load_benchmark(check_inputs(cads, scans, "seen", "gt"), cache), cache


def test_benchmark_alignment(bench):
    b, _ = bench
    assert b.num_cads == 12 and b.num_queries == 24
    assert b.cad_occupancy.shape == (12, 32, 32, 32)
    # ground truth rows point at the CAD each crop came from (same category)
    for q, gt in enumerate(b.ground_truth):
        assert b.cad_categories[gt[0]] == b.query_categories[q]
        assert len(gt) == 2


def test_oracle_scores_give_perfect_metrics(bench):
    b, _ = bench
    scores = np.zeros((b.num_queries, b.num_cads), np.float32)
    for q, gt in enumerate(b.ground_truth):
        scores[q, gt[0]] = 2.0
        scores[q, gt[1]] = 1.0
    summary, top5 = evaluate_scores(b, scores)
    m = summary["metrics"]
    assert m["top1"] == m["top5"] == m["cat"] == m["rq"] == m["mrr"] == m["iou1"] == m["recall100"] == 1.0
    assert top5.shape == (b.num_queries, 5)


def test_runner_methods_and_report(bench):
    b, cache = bench
    ctx = Context(seed=0, cache_dir=cache)
    results = run(b, ["random", "d2", "proxy_geo"], ctx, log=lambda _: None)
    for r in results.values():
        assert set(r["metrics"]) == {"top1", "top5", "cat", "iou1", "iou5", "rq", "mrr", "recall100"}
        assert r["seconds_per_query"] > 0
    # the masked IoU proxy sees the very grid the crop came from; but the 4 CADs of a category
    # differ only in proportions, which box filling removes from the grids: so the category is
    # right and the ground truth is within the top 5, while the top 1 is partly a tie
    assert results["proxy_geo"]["metrics"]["cat"] >= 0.9
    assert results["proxy_geo"]["metrics"]["top5"] >= 0.9
    assert results["proxy_geo"]["metrics"]["top1"] > results["random"]["metrics"]["top1"]
    assert results["d2"]["metrics"]["cat"] > results["random"]["metrics"]["cat"]
    doc = build_document(results, {"protocol": "seen", "boxes": "gt", "num_queries": b.num_queries,
                                   "num_cads": b.num_cads, "command": "cadret evaluate ..."})
    json.dumps(doc)  # serialisable, without the in-memory top-5
    assert "_top5" not in doc["methods"]["d2"]
    text = markdown(doc)
    assert "| Random |" in text and "Proxy brute force" not in text.split("Proxy similarity used")[0]


@pytest.mark.slow
def test_proxy_brute_force_speed_is_reported(bench):
    b, cache = bench
    results = run(b, ["d2", "proxy_combined"], Context(seed=0, cache_dir=cache), log=lambda _: None)
    assert results["proxy_combined"]["seconds_per_query"] > 0
    assert results["proxy_combined"]["metrics"]["cat"] >= 0.9
