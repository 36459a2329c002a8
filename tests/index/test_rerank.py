"""index.rerank.rank_candidates on a small real CadIndex: heading choice and order."""

from __future__ import annotations

import numpy as np

from geometry.overlap import pack_grids
from index.faiss_index import CadIndex, CadRecord
from index.rerank import BOX_SEARCH, Ranking, rank_candidates


def _index(n=30, seed=0):
    rng = np.random.default_rng(seed)
    grids = rng.random((n, 32, 32, 32)) > 0.8
    recs = [CadRecord(f"s/m{i}", "s", f"m{i}", "chair", "", (0.0, 0.0, 0.0), tuple(rng.uniform(0.2, 1.0, 3)))
            for i in range(n)]
    return CadIndex(rng.normal(size=(n, 16)).astype(np.float32), recs, grids=pack_grids(grids)), grids


def test_heading_by_cosine_takes_each_cads_best_cosine_heading():
    index, grids = _index()
    rng = np.random.default_rng(1)
    q_grids = grids[:4]
    q_scales = index.scales[:4].astype(np.float32)
    emb = rng.normal(size=(4, 16)).astype(np.float32)
    emb /= np.linalg.norm(emb, axis=1, keepdims=True)
    rows = np.tile(np.arange(index.size), (4, 1))
    by_cos = rank_candidates(index, q_grids, q_scales, emb, rows, Ranking(10, 30, heading_by="cosine"))
    cos = emb @ index.embeddings.T
    assert np.array_equal(by_cos.heading, cos[:, by_cos.rows].argmax(axis=0))
    by_score = rank_candidates(index, q_grids, q_scales, emb, rows, Ranking(10, 30))
    assert list(by_score.score) == sorted(by_score.score, reverse=True)
    # query heading h is CAD h's own grid: by score, CAD h wins at heading h with geometry 1
    for h in range(4):
        pos = list(by_score.rows).index(h)
        assert by_score.heading[pos] == h and by_score.geometry[pos] > 0.999


def test_box_search_finds_a_cad_seen_in_a_box_too_loose_and_reports_the_box():
    from geometry.overlap import resize_grid, resize_scale, surface_shell

    rng = np.random.default_rng(2)
    n = 12
    solids = np.zeros((n, 32, 32, 32), bool)
    for i in range(n):  # boxes of distinct proportions, filling the inner grid in X
        y, z = 6 + i, 20 - i // 2
        solids[i, 2:30, 2:2 + y, 2:2 + z] = True
    recs = [CadRecord(f"s/m{i}", "s", f"m{i}", "chair", "", (0.0, 0.0, 0.0), (1.0, 0.3 + 0.02 * i, 0.5))
            for i in range(n)]
    index = CadIndex(rng.normal(size=(n, 16)).astype(np.float32), recs,
                     grids=pack_grids(surface_shell(solids)))
    # CAD 5 seen in a box 1/0.94 too long in X: its grid is CAD 5's, shrunk in X
    loose = (1 / 0.94, 1.0, 1.0)
    q = resize_grid(solids[5], loose)[None]
    qs = resize_scale(index.scales[5], loose)[None].astype(np.float32)
    emb = index.embeddings[5:6]
    rows = np.arange(n)[None]
    given = rank_candidates(index, q, qs, emb, rows, Ranking(3, n, box_scales=BOX_SEARCH[1]))
    searched = rank_candidates(index, q, qs, emb, rows, Ranking(3, n, box_scales=BOX_SEARCH[4]))
    assert searched.rows[0] == 5 and BOX_SEARCH[4][searched.box[0]] == (0.94, 1.0, 1.0)
    g_given = given.geometry[list(given.rows).index(5)] if 5 in given.rows else 0.0
    assert searched.geometry[0] > g_given + 0.1
    assert np.all(given.box == 0) and searched.heading[0] == 0
    # one box: exactly the ranking without the search
    plain = rank_candidates(index, q, qs, emb, rows, Ranking(3, n, box_scales=((1.0, 1.0, 1.0),)))
    assert np.array_equal(plain.rows, given.rows) and np.allclose(plain.score, given.score)
