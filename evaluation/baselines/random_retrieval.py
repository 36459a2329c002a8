"""Random retrieval: every query ranks the database by seeded uniform noise (the chance floor)."""

from __future__ import annotations

import time

import numpy as np

from evaluation.baselines.base import MethodResult

NAME = "random"


def score(benchmark, context) -> MethodResult:
    """Returns uniform random scores (Q, C) drawn from ``context.seed``."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(context.seed)
    scores = rng.random((benchmark.num_queries, benchmark.num_cads), dtype=np.float32)
    dt = time.perf_counter() - t0
    return MethodResult(scores=scores, seconds_per_query=dt / max(benchmark.num_queries, 1))
