"""What every retrieval method gives the runner: scores over the whole CAD database.

A method module exposes ``NAME`` and ``score(benchmark, context) -> MethodResult``; the
runner ranks the scores, computes the metrics and times nothing itself, so each method times
exactly its own query-side work (``seconds_per_query``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class MethodResult:
    """Scores of one method on a benchmark.

    scores: (Q, C) float32 similarity of each test query to each database CAD, higher better.
    seconds_per_query: wall time of the query side (embedding + search, or brute force).
    train_seconds: wall time spent training in this run (0 when cached or untrained).
    notes: free-form facts for the report (checkpoint path, epochs, cache hit ...).
    """

    scores: np.ndarray
    seconds_per_query: float
    train_seconds: float = 0.0
    notes: dict[str, object] = field(default_factory=dict)
    extra: dict[str, np.ndarray] = field(default_factory=dict)  # per-query arrays, not written to JSON


@dataclass(frozen=True)
class Context:
    """Run-wide settings handed to every method.

    seed: base seed of every random choice.
    cache_dir: where trained baseline checkpoints and database voxels are cached.
    checkpoint: the trained model checkpoint under evaluation ("ours"), or None.
    steps: optimiser steps of each trained baseline (short by design).
    train_batch: training batch size of the baselines (also the in-batch CAD count).
    train_neighbours: m > 0: the weakly-supervised ablations that can (top-k, listwise, MSE)
        train on proxy-neighbour batches, each scan bringing its proxy top-m CADs, as
        `cadret train --neighbours m`; 0: each scan its top-1 (the paper's batch).
    train_subset: 0 = the whole train split for the weakly-supervised ablations (reusing the
        proxy matrix of `cadret train`); N > 0 = a seeded subset of N crops (a cheaper proxy).
    batch_size: embedding batch size.
    threads: torch intra-op threads.
    retrain: ignore cached baseline checkpoints and train again.
    proxy_cache: proxy cache folder (None: ``<scans>/proxy``, the default of `cadret train`).
    """

    seed: int = 0
    cache_dir: Path = Path(".cache/cadret/evaluation")
    checkpoint: Path | None = None
    steps: int = 150
    train_batch: int = 32
    train_subset: int = 0
    train_neighbours: int = 0
    batch_size: int = 64
    threads: int = 2
    retrain: bool = False
    proxy_cache: Path | None = None


def cosine_scores(queries: np.ndarray, cads: np.ndarray) -> np.ndarray:
    """Returns (Q, C) float32 dot products of (Q, E) and (C, E) L2-normalised embeddings."""
    q = np.asarray(queries, dtype=np.float32)
    c = np.asarray(cads, dtype=np.float32)
    if q.ndim != 2 or c.ndim != 2 or q.shape[1] != c.shape[1]:
        raise ValueError(f"embeddings must be (Q, E) and (C, E), got {q.shape} and {c.shape}")
    return q @ c.T  # (Q, C)
