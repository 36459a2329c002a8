"""Handcrafted global descriptor: the D2 shape distribution (Osada et al. 2002).

Both scan crops and CADs are described from their 32^3 occupancy grids, so the descriptor
sees exactly what the learned methods see. Points: the centres of occupied voxels that touch
an empty 6-neighbour (the surface), mapped back to metric-free box coordinates with the aspect
restored by the scale vector (the box diagonal is 1). D2: a histogram of the distances
between random point pairs, square-rooted and L2-normalised, so the dot product is the
Bhattacharyya coefficient of the two histograms.
"""

from __future__ import annotations

import time

import numpy as np
from scipy import ndimage

from evaluation.baselines.base import MethodResult, cosine_scores

NAME = "d2"
NUM_POINTS = 1024   # as the paper's FPFH / SHOT baselines
NUM_PAIRS = 8192
NUM_BINS = 48
MAX_DISTANCE = 1.2  # box diagonal is 1; padding lets points lie slightly outside


def surface_points(occupancy: np.ndarray, scale: np.ndarray, padding: int = 2) -> np.ndarray:
    """Returns (N, 3) box-frame surface points of one grid, the box diagonal being 1.

    Args:
        occupancy: (R, R, R) bool grid, box filled into the inner R - 2 * padding voxels.
        scale: (3,) unit-norm box extents (the aspect).
    """
    occ = np.asarray(occupancy, dtype=bool)
    r = occ.shape[0]
    surface = occ & ~ndimage.binary_erosion(occ)
    idx = np.argwhere(surface).astype(np.float64)  # (N, 3)
    unit = (idx + 0.5 - padding) / (r - 2 * padding) - 0.5  # unit box coordinates
    return unit * np.asarray(scale, dtype=np.float64)[None, :]


def d2_descriptor(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Returns the (NUM_BINS,) float32 sqrt-normalised D2 histogram of (N, 3) points."""
    if len(points) < 2:
        return np.full(NUM_BINS, 1.0 / np.sqrt(NUM_BINS), dtype=np.float32)
    pts = points[rng.integers(0, len(points), size=min(NUM_POINTS, len(points)))]
    a = rng.integers(0, len(pts), size=NUM_PAIRS)
    b = rng.integers(0, len(pts), size=NUM_PAIRS)
    d = np.linalg.norm(pts[a] - pts[b], axis=1)
    hist, _ = np.histogram(d, bins=NUM_BINS, range=(0.0, MAX_DISTANCE))
    h = np.sqrt(hist.astype(np.float64) / max(hist.sum(), 1))
    return (h / max(np.linalg.norm(h), 1e-12)).astype(np.float32)


def describe(occupancy: np.ndarray, scale: np.ndarray, seed: int) -> np.ndarray:
    """Returns (N, NUM_BINS) D2 descriptors of (N, R, R, R) grids with (N, 3) scales."""
    rng = np.random.default_rng(seed)
    return np.stack([d2_descriptor(surface_points(o, s), rng) for o, s in zip(occupancy, scale, strict=True)])


def score(benchmark, context) -> MethodResult:
    """Returns D2 similarities of every test query to every CAD."""
    cads = describe(benchmark.cad_occupancy, benchmark.cad_scale, context.seed)
    t0 = time.perf_counter()
    queries = describe(benchmark.query_occupancy, benchmark.query_scale, context.seed + 1)
    scores = cosine_scores(queries, cads)
    dt = time.perf_counter() - t0
    return MethodResult(scores=scores, seconds_per_query=dt / max(benchmark.num_queries, 1))
