"""The served pipeline as evaluation methods: the checkpoint's learned candidates, heading search
and geometric re-ranking, ranked by ``index.rerank.rank_candidates`` (what the service runs).

The CAD database is put in a real ``CadIndex`` (FAISS, bit-packed grids); each query is embedded
under each of its headings, searched, and ranked. The runner needs scores over the whole
database: the ranked matches get ``2 + rank score`` (above everything), the other CADs their
best cosine over the headings (below them), so the ranking is the pipeline's.
"""

from __future__ import annotations

import time

import numpy as np

from evaluation.baselines.base import MethodResult
from index.rerank import RERANK, SIZE_TAU


def database_index(cad_ids, categories, occupancy: np.ndarray, scale: np.ndarray, embeddings: np.ndarray,
                   metric_extents: np.ndarray | None = None):
    """Returns a flat ``CadIndex`` of a CAD database held as arrays (solid grids): embeddings,
    bit-packed surface shells as the served index holds them, box proportions (the records'
    extents; placements are not needed here) and real sizes ((C, 3), NaN rows where unknown)."""
    from geometry.overlap import pack_grids, surface_shell
    from index.faiss_index import CadIndex, CadRecord

    sizes = [None] * len(cad_ids) if metric_extents is None else [
        tuple(float(v) for v in m) if np.all(np.isfinite(m)) else None for m in metric_extents]
    records = [CadRecord(cad_id=str(c), synset=str(s), model_id=str(c).split("/")[-1], category=str(s),
                         mesh_path="", center=(0.0, 0.0, 0.0), extents=tuple(float(v) for v in sc), metric_extents=m)
               for c, s, sc, m in zip(cad_ids, categories, scale, sizes, strict=True)]
    return CadIndex(embeddings, records, "flat", grids=pack_grids(surface_shell(occupancy)))


def ranked_rows(encoder, index, occupancy: np.ndarray, scale: np.ndarray, headings: int, rerank: int,
                top_k: int, batch_size: int = 64, heading_by: str = "score", box_search: int = 1,
                cosine_weight: float | None = None, excess: float | None = None,
                floor_layers: int | None = None, sizes: np.ndarray | None = None, size_tau: float | None = SIZE_TAU,
                size_prior: float | None = None):
    """Yields per query its ``index.rerank.Ranked`` and its embeddings under each heading: the
    served pipeline on (Q, R, R, R) grids with (Q, 3) proportions, ``batch_size`` at a time.
    ``sizes``: (Q,) the queries' box diagonals in metres (None: sizes not compared);
    ``size_tau``: the size term's width (None: off); ``size_prior``: the size's weight in choosing
    the re-ranked candidates (None: the service's, ``index.rerank.SIZE_PRIOR``)."""
    from geometry.overlap import turn_grid, turn_scale
    from index.rerank import (
        BOX_SEARCH,
        COSINE_WEIGHT,
        EXCESS,
        FLOOR_LAYERS,
        HEADING_TURNS,
        SIZE_PRIOR,
        Ranking,
        box_size,
        candidate_pool,
        rank_candidates,
    )
    from model.encoder import embed_numpy

    turns = HEADING_TURNS[headings]
    ranking = Ranking(top_k=max(top_k, 1), rerank=rerank, heading_by=heading_by, box_scales=BOX_SEARCH[box_search],
                      cosine_weight=COSINE_WEIGHT if cosine_weight is None else cosine_weight,
                      excess=EXCESS if excess is None else excess,
                      floor_layers=FLOOR_LAYERS if floor_layers is None else floor_layers,
                      size_tau=size_tau, size_prior=SIZE_PRIOR if size_prior is None else size_prior)
    h = len(turns)
    for start in range(0, len(occupancy), batch_size):
        stop = min(start + batch_size, len(occupancy))
        grids = np.stack([turn_grid(occupancy[i], k) for i in range(start, stop) for k in turns])
        scales = np.stack([turn_scale(scale[i], k) for i in range(start, stop) for k in turns]).astype(np.float32)
        emb = embed_numpy(encoder, grids, scales, batch_size=batch_size, device="cpu")
        _, rows = index.search(emb, candidate_pool(ranking, sizes is not None))
        for j in range(stop - start):
            part = slice(j * h, (j + 1) * h)
            size = None if sizes is None else box_size(sizes[start + j])
            yield rank_candidates(index, grids[part], scales[part], emb[part], rows[part], ranking, size), emb[part]


def pipeline_scores(encoder, benchmark, context, headings: int, rerank: int) -> MethodResult:
    """Returns the (Q, C) scores of the served pipeline with ``headings`` quarter turns tried per
    query and ``rerank`` candidates re-ranked (0: learned only)."""
    import torch

    from model.encoder import embed_numpy

    torch.set_num_threads(context.threads)
    cads = embed_numpy(encoder, benchmark.cad_occupancy, benchmark.cad_scale,
                       batch_size=context.batch_size, device="cpu")
    index = database_index(benchmark.cad_ids, benchmark.cad_categories, benchmark.cad_occupancy,
                           benchmark.cad_scale, cads, benchmark.cad_metric_extents)
    scores = np.empty((benchmark.num_queries, benchmark.num_cads), dtype=np.float32)
    top_geometry = np.zeros(benchmark.num_queries)  # what the service's confidence reads
    t0 = time.perf_counter()
    # every re-ranked candidate in its served order, so recall@100 reads the served ranking
    ranked_all = ranked_rows(encoder, index, benchmark.query_occupancy, benchmark.query_scale, headings,
                             rerank, max(rerank, 5), context.batch_size, sizes=benchmark.query_sizes)
    for i, (ranked, emb) in enumerate(ranked_all):
        row_scores = (emb @ index.embeddings.T).max(axis=0)  # best cosine, in [-1, 1]
        row_scores[ranked.rows] = 2.0 + ranked.score
        scores[i] = row_scores
        top_geometry[i] = ranked.geometry[0] if ranked.rows.size else 0.0
    dt = time.perf_counter() - t0
    return MethodResult(scores=scores, seconds_per_query=dt / max(benchmark.num_queries, 1),
                        notes={"headings": headings, "rerank": rerank, "checkpoint": str(context.checkpoint),
                               "reliability": _reliability(context.checkpoint, benchmark, scores, top_geometry)},
                        extra={"top_geometry": top_geometry})


def _reliability(checkpoint, benchmark, scores, top_geometry) -> list[dict]:
    """The checkpoint's calibrated confidence against how often the top match's category is
    right, in bins (empty without a calibration file)."""
    from evaluation.calibration import reliability_table
    from readers.calibration import read_calibration

    calibration = read_calibration(checkpoint) if checkpoint is not None else None
    if calibration is None:
        return []
    top = scores.argmax(axis=1)
    correct = benchmark.cad_categories[top] == benchmark.query_categories
    return reliability_table(np.array([calibration(g) for g in top_geometry]), correct)


def _score(benchmark, context, headings: int, rerank: int) -> MethodResult:
    from model.checkpoint import load_checkpoint

    if context.checkpoint is None:
        raise ValueError("the pipeline methods need `--checkpoint`")
    encoder = load_checkpoint(context.checkpoint).encoder.eval()
    return pipeline_scores(encoder, benchmark, context, headings, rerank)


def score_h4(benchmark, context) -> MethodResult:
    """Learned only, 4 headings."""
    return _score(benchmark, context, 4, 0)


def score_rerank(benchmark, context) -> MethodResult:
    """Learned top RERANK re-ranked, the box heading as given."""
    return _score(benchmark, context, 1, RERANK)


def score_rerank_h4(benchmark, context) -> MethodResult:
    """Learned top RERANK over 4 headings, re-ranked: the service's defaults."""
    return _score(benchmark, context, 4, RERANK)
