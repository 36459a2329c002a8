"""Ranking an object's learned candidates: heading search and geometric re-ranking.

An object is searched under H headings (quarter turns of its box about +Y). Its candidates are
the union of the rows FAISS returned for each heading; each keeps its best heading. Without
re-ranking they are ordered by the embedding cosine; with it the ``rerank`` best by cosine are
re-scored by grid overlap times box-proportion agreement (``geometry.overlap``), which needs
nothing but the query grid and the CAD grids the index holds (both as surface shells), and, when
the query's box is in metres and the CADs have real sizes, by the agreement of the two sizes. The service
(``service.query.retrieve``) and the evaluation (``evaluation.baselines.rerank``) both rank
through ``rank_candidates``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from geometry.grid import DEFAULT_GRID
from geometry.overlap import (
    floor_mask,
    pack_grids,
    packed_overlap,
    popcounts,
    resize_grid,
    resize_scale,
    scale_agreement,
    size_agreement,
    surface_shell,
)
from index.store import prefetch_rows

HEADING_TURNS: dict[int, tuple[int, ...]] = {1: (0,), 2: (0, 2), 4: (0, 1, 2, 3)}
"""``heading_search`` -> the quarter turns about the box's up axis tried per object."""

OVERLAP_KIND = "iou"
"""The grid overlap re-ranking scores by (``geometry.overlap.packed_overlap``; docs/EXPERIMENTS.md)."""

SCALE_TAU = 0.2
"""Width of the box-proportion agreement ``exp(-||s_q - s_c||^2 / tau^2)`` in the re-rank score."""

EXCESS = 0.5
"""Weight of the query's voxels no CAD surface explains in the re-rank overlap's union
(``geometry.overlap.packed_overlap``): clutter in a box costs half of what a missing CAD surface
costs (docs/EXPERIMENTS.md, "Clutter at half weight"); 1 is the plain IoU."""

def floor_layers(padding: int) -> int:
    """Bottom voxel layers (Y) left out of the re-rank overlap on both sides for grids of this
    ``padding``: the padding's and the box's lowest. An object on the floor is never scanned
    from below, and the floor fills that layer of every query, where it rewarded the CADs with a
    closed bottom over the ones on legs (docs/EXPERIMENTS.md, "The floor out of the re-rank
    overlap")."""
    return padding + 1


FLOOR_LAYERS = floor_layers(DEFAULT_GRID.padding)
"""``floor_layers`` of the default grid (padding 2): 3; 0 reads every layer."""

SIZE_TAU = 1.0
"""Width of the real-size agreement ``exp(-ln(d_q / d_c)^2 / tau^2)`` of box diagonals that
multiplies a re-ranked score's geometry part (``geometry.overlap.size_agreement``); None: off.
Wide on purpose: a scanned box is smaller than its object where the scan is partial, and the
right CAD's own size is only its category's (docs/EXPERIMENTS.md, "Real size in the re-rank")."""

SIZE_RANGE = (0.03, 15.0)
"""Box diagonals (metres) whose size is compared: outside, the coordinates are most likely in
other units (centimetres, millimetres), where every CAD would look equally wrong."""


def box_size(diagonal: float) -> float | None:
    """The size the re-rank compares for a box of this diagonal (metres): itself inside
    ``SIZE_RANGE``, else None (not compared)."""
    d = float(diagonal)
    return d if SIZE_RANGE[0] <= d <= SIZE_RANGE[1] else None


SIZE_PRIOR = 0.4
"""Weight mu of the real-size agreement in choosing which learned candidates are re-ranked: they
are the ``rerank`` best by ``cosine - mu ln(d_q / d_c)^2``; 0: by cosine alone."""

SIZE_POOL = 2
"""How many times ``rerank`` rows FAISS returns per heading when the size prior chooses among them."""


def candidate_pool(ranking: Ranking, sized: bool = True) -> int:
    """Rows to ask FAISS for per heading: what the ranking keeps and re-ranks, ``SIZE_POOL``
    times more when the size prior will choose the re-ranked ones among them (``sized``: the
    query has a real size)."""
    n = max(ranking.top_k, ranking.rerank)
    prior = sized and ranking.rerank > 0 and ranking.size_prior > 0 and ranking.size_tau is not None
    return n * SIZE_POOL if prior else n


def candidate_scores(cosines: np.ndarray, size: float | None, cad_sizes: np.ndarray,
                     ranking: Ranking) -> np.ndarray:
    """Returns (C,) what the re-ranked candidates are chosen by: each CAD's best cosine, minus
    ``ranking.size_prior`` ln(size / d_c)^2 when the query's box has a real ``size`` and the
    ranking compares sizes (a CAD of unknown size loses nothing)."""
    if size is None or not ranking.size_prior > 0 or ranking.size_tau is None:
        return cosines
    return cosines + ranking.size_prior * np.log(size_agreement(size, cad_sizes, 1.0))


COSINE_WEIGHT = 0.1
"""Share of the (clipped) cosine in a re-ranked score: ``(1 - w) geometry + w cosine``."""

RERANK = 200
"""Learned candidates re-ranked by default (docs/EXPERIMENTS.md)."""

BOX_SEARCH: dict[int, tuple[tuple[float, float, float], ...]] = {
    1: ((1.0, 1.0, 1.0),),
    4: ((1.0, 1.0, 1.0), (0.94, 1.0, 1.0), (1.0, 1.0, 0.94), (0.94, 1.0, 0.94)),
}
"""``box_search`` -> the box extents' factors (x, y, z) each heading is re-ranked under: the box as
given, and 6% tighter along X, Z and both, since boxes fitted to scanned points come out looser
than the object (docs/EXPERIMENTS.md, "box search")."""

BOX_SCALES = BOX_SEARCH[1]
"""The box factors re-ranking tries by default: the box as given. Box search helps on simulated
fitted boxes but not on the real scene (docs/EXPERIMENTS.md), so it is the request's choice."""

PREFETCH = True
"""Advise the kernel of the candidates' mapped grid pages before gathering them
(``index.store.prefetch_rows``; bench/bench_scale.py rerank measures both)."""


@dataclass(frozen=True)
class Ranking:
    """How to rank: ``top_k`` kept; ``rerank`` learned candidates re-scored (0: cosine only)."""

    top_k: int
    rerank: int = 0
    overlap: str = OVERLAP_KIND
    scale_tau: float = SCALE_TAU
    cosine_weight: float = COSINE_WEIGHT
    heading_by: str = "score"  # "score": each CAD's heading by its re-rank score; "cosine": by cosine
    box_scales: tuple[tuple[float, float, float], ...] = BOX_SCALES  # re-ranked boxes per heading
    excess: float = EXCESS  # weight of query voxels no CAD surface explains in the "iou" union
    floor_layers: int = FLOOR_LAYERS  # bottom layers of both grids the overlap does not read
    size_tau: float | None = SIZE_TAU  # real-size agreement width; None: sizes not compared
    size_prior: float = SIZE_PRIOR  # weight of the size log-agreement in choosing the re-ranked candidates


@dataclass(frozen=True)
class Ranked:
    """An object's matches, best first: index ``rows``, the position in the object's headings
    each matched at, ``score`` in [0, 1], cosine ``similarity`` and re-rank ``geometry`` at that
    heading (NaN where the index holds no grids), and the position in ``Ranking.box_scales`` of
    the box each was re-ranked in (0, the box as given, when not re-ranked)."""

    rows: np.ndarray
    heading: np.ndarray
    score: np.ndarray
    similarity: np.ndarray
    geometry: np.ndarray
    box: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.box is None:
            object.__setattr__(self, "box", np.zeros(len(self.rows), dtype=np.int64))


def geometry_scores(index, rows: np.ndarray, grids: np.ndarray, scales: np.ndarray,
                    ranking: Ranking) -> np.ndarray:
    """Returns (H, C) re-rank similarities in [0, 1] of query grids (H, R, R, R) with box
    proportions (H, 3) and the CADs at ``rows`` (C,): the overlap of the query's surface shell
    with each CAD's (``CadIndex.grids``) above ``ranking.floor_layers`` times proportion
    agreement. Surfaces with surfaces: a scan shows a surface, and a CAD's own solid grid as
    query still scores 1."""
    if PREFETCH:
        prefetch_rows(index.grids, rows)
    queries = pack_grids(surface_shell(grids))
    cads, counts = index.grids[rows], index.grid_counts[rows]
    if ranking.floor_layers:
        keep = floor_mask(grids.shape[-1], ranking.floor_layers)
        queries, cads = queries & keep, cads & keep
        counts = popcounts(cads)
    overlap = packed_overlap(queries, cads, ranking.overlap, counts, excess=ranking.excess)
    return overlap * scale_agreement(scales, index.scales[rows], ranking.scale_tau)


def _best_heading(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """(H, C) -> (C,) the heading of each column with the best ``primary``, ties to ``secondary``."""
    top = primary == primary.max(axis=0, keepdims=True)
    return np.argmax(np.where(top, secondary, -np.inf), axis=0)


def rank_candidates(index, grids: np.ndarray, scales: np.ndarray, embeddings: np.ndarray,
                    rows: np.ndarray, ranking: Ranking, size: float | None = None) -> Ranked:
    """Returns the ranked matches of one object searched under each of its H headings.

    Args:
        index: the searched ``CadIndex`` (embeddings, grids, scales).
        grids: (H, R, R, R) bool, the object's grid under each heading; scales: (H, 3).
        embeddings: (H, E) their unit embeddings.
        rows: (H, n) the learned candidates of each heading (-1 where filters left fewer).
        ranking: how many to keep and re-rank.
        size: the diagonal of the object's box in metres; None when the box is not metric (a
            voxel grid sent without one): then sizes are not compared.

    Each CAD keeps its best heading: by the re-rank score when re-ranked (ties by cosine), by
    the cosine otherwise. The order is by score, then cosine, then index row. A re-ranked
    score is ``(1 - cosine_weight) geometry x size + cosine_weight cosine`` (cosine clipped to
    [0, 1]; size the real-size agreement, 1 without ``size`` or ``ranking.size_tau``; the
    reported ``geometry`` leaves it out, so confidence keeps its calibration). When re-ranking,
    each heading is also scored in the boxes of ``ranking.box_scales``
    (``geometry.overlap.resize_grid``), and a CAD keeps its best heading and box.
    """
    boxes = len(ranking.box_scales)
    if boxes > 1 and ranking.rerank > 0 and index.grids is not None:
        # every heading once more per box: each CAD keeps its best (heading, box) pair
        grids = np.stack([resize_grid(g, f) for g in grids for f in ranking.box_scales])
        scales = np.stack([resize_scale(s, f) for s in scales for f in ranking.box_scales]).astype(np.float32)
        embeddings = np.repeat(embeddings, boxes, axis=0)
        rows = np.repeat(np.asarray(rows), boxes, axis=0)
        ranked = rank_candidates(index, grids, scales, embeddings, rows, replace(ranking, box_scales=((1.0, 1.0, 1.0),)),
                                 size)
        return Ranked(ranked.rows, ranked.heading // boxes, ranked.score, ranked.similarity, ranked.geometry,
                      ranked.heading % boxes)
    rows = np.asarray(rows)
    cand = np.unique(rows[rows >= 0])  # (C,) sorted
    empty = np.zeros(0)
    if cand.size == 0:
        return Ranked(cand, cand, empty, empty, empty)
    cosines = embeddings @ index.embeddings[cand].T  # (H, C), exact for every heading
    has_grids = index.grids is not None
    if ranking.rerank > 0 and has_grids:
        chosen_by = candidate_scores(cosines.max(axis=0), size, index.metric_sizes[cand], ranking)
        keep = np.lexsort((cand, -chosen_by))[:ranking.rerank]
        cand, cosines = cand[keep], cosines[:, keep]
        geometry = geometry_scores(index, cand, grids, scales, ranking)  # (H, C)
        w = ranking.cosine_weight
        sized = geometry
        if size is not None and ranking.size_tau is not None:
            sized = geometry * size_agreement(size, index.metric_sizes[cand], ranking.size_tau)[None]
        scores = (1.0 - w) * sized + w * np.clip(cosines, 0.0, 1.0)
        heading = _best_heading(cosines, scores) if ranking.heading_by == "cosine" else _best_heading(scores, cosines)
        cols = np.arange(cand.size)
        sim, geo, score = cosines[heading, cols], geometry[heading, cols], scores[heading, cols]
        order = np.lexsort((cand, -sim, -score))[:ranking.top_k]
        return Ranked(cand[order], heading[order], score[order], sim[order], geo[order])
    heading = _best_heading(cosines, cosines)
    sim = cosines[heading, np.arange(cand.size)]
    order = np.lexsort((cand, -sim))[:ranking.top_k]
    rows, heading, sim = cand[order], heading[order], sim[order]
    geo = np.full(rows.size, np.nan)
    if has_grids:  # the kept matches' geometry all the same: what confidence reads
        geo = geometry_scores(index, rows, grids, scales, ranking)[heading, np.arange(rows.size)]
    return Ranked(rows, heading, np.clip(sim, 0.0, 1.0), sim, geo)
