"""index.rerank.rank_candidates on a small real CadIndex: heading choice and order."""

from __future__ import annotations

import numpy as np
import pytest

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


def test_the_floor_layers_are_out_of_the_overlap_on_both_sides():
    """A table on legs scanned standing on the floor: with the floor layers out, the floor slab
    costs nothing (the table scores 1); with every layer read it costs the table and it counts
    for a closed-bottom cabinet of the same box, whose bottom face it matches. The scores are
    the hand counts above the floor layers."""
    from geometry.overlap import surface_shell
    from index.rerank import FLOOR_LAYERS, geometry_scores

    table = np.zeros((32, 32, 32), bool)
    table[2:30, 26:30, 2:30] = True  # the top
    for x, z in ((2, 2), (2, 27), (27, 2), (27, 27)):
        table[x:x + 3, 2:26, z:z + 3] = True  # four legs down to the box bottom
    cabinet = np.zeros((32, 32, 32), bool)
    cabinet[2:30, 2:30, 2:30] = True
    solids = np.stack([table, cabinet])
    shells = surface_shell(solids)
    recs = [CadRecord(f"s/m{i}", "s", f"m{i}", "c", "", (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)) for i in range(2)]
    index = CadIndex(np.eye(2, 16, dtype=np.float32), recs, grids=pack_grids(shells))
    scan = shells[0].copy()
    scan[:, 1:3, :] = True  # the floor: the padding's top layer and the box's lowest layer
    scales = index.scales[:1].astype(np.float32)
    rows = np.arange(2)
    floor_out = geometry_scores(index, rows, scan[None], scales, Ranking(2, 2))[0]
    every = geometry_scores(index, rows, scan[None], scales, Ranking(2, 2, floor_layers=0))[0]
    assert floor_out[0] > 0.999 and every[0] < 0.8 and every[1] > floor_out[1]
    q, c = surface_shell(scan[None])[0][:, FLOOR_LAYERS:], shells[:, :, FLOOR_LAYERS:]
    inter = (q & c).sum(axis=(1, 2, 3))
    want = inter / (c.sum(axis=(1, 2, 3)) + 0.5 * (q.sum() - inter))
    np.testing.assert_allclose(floor_out, want)


def test_the_box_size_moves_the_cad_of_its_real_size_up_and_leaves_the_geometry_as_it_was():
    """Two CADs of the same grid and proportions, one the box's real size, one three times it:
    without a size they tie (the cosine orders them); with the box's size the right-sized one
    leads by the size term's factor; the reported geometry is the same either way."""
    from dataclasses import replace

    from geometry.overlap import surface_shell
    from index.rerank import SIZE_TAU, box_size

    solid = np.zeros((32, 32, 32), bool)
    solid[4:28, 4:20, 6:26] = True
    recs = [CadRecord(f"s/m{i}", "s", f"m{i}", "chair", "", (0.0, 0.0, 0.0), (1.0, 0.7, 0.8), (0.5 * k, 0.35 * k, 0.4 * k))
            for i, k in enumerate((3.0, 1.0))]
    emb = np.array([[1.0, 0.0], [0.8, 0.6]], np.float32)  # the wrong size has the better cosine
    index = CadIndex(emb, recs, grids=pack_grids(surface_shell(np.stack([solid, solid]))))
    q, qs, qe = solid[None], index.scales[:1].astype(np.float32), np.array([[1.0, 0.0]], np.float32)
    rows = np.array([[0, 1]])
    size = float(np.linalg.norm([0.5, 0.35, 0.4]))
    plain = rank_candidates(index, q, qs, qe, rows, Ranking(2, 2))
    sized = rank_candidates(index, q, qs, qe, rows, Ranking(2, 2), size)
    off = rank_candidates(index, q, qs, qe, rows, replace(Ranking(2, 2), size_tau=None), size)
    assert list(plain.rows) == [0, 1] and list(off.rows) == [0, 1] and np.allclose(off.score, plain.score)
    assert list(sized.rows) == [1, 0]
    g = plain.geometry[0]
    assert np.allclose(sized.geometry, [g, g]) and g > 0.99
    w = Ranking(2, 2).cosine_weight
    assert sized.score[1] == pytest.approx((1 - w) * g * np.exp(-np.log(1 / 3) ** 2 / SIZE_TAU**2) + w * 1.0)
    assert sized.score[0] == pytest.approx((1 - w) * g + w * 0.8)
    assert box_size(size) == size and box_size(50.0) is None and box_size(0.01) is None  # centimetres, millimetres


def test_the_size_prior_chooses_which_candidates_are_re_ranked():
    """Three CADs, re-rank 2: by cosine alone the two of the wrong size are re-ranked and the
    right-sized one (third by cosine) is never scored; the size prior swaps it in for the worst
    cosine of the wrong size, exactly where cos - mu ln(ratio)^2 says so. No size, the prior at 0
    or the size term off (`real_size: false`) leave the choice to the cosine."""
    from dataclasses import replace

    from geometry.overlap import surface_shell
    from index.rerank import SIZE_POOL, SIZE_PRIOR, candidate_pool

    solid = np.zeros((32, 32, 32), bool)
    solid[4:28, 4:20, 6:26] = True
    base = np.array([0.5, 0.35, 0.4])
    recs = [CadRecord(f"s/m{i}", "s", f"m{i}", "chair", "", (0.0, 0.0, 0.0), (1.0, 0.7, 0.8), tuple(base * k))
            for i, k in enumerate((3.0, 2.0, 1.0))]
    emb = np.array([[1.0, 0.0], [0.95, np.sqrt(1 - 0.95**2)], [0.9, np.sqrt(1 - 0.9**2)]], np.float32)
    index = CadIndex(emb, recs, grids=pack_grids(surface_shell(np.stack([solid] * 3))))
    q, qs, qe = solid[None], index.scales[:1].astype(np.float32), np.array([[1.0, 0.0]], np.float32)
    rows, size = np.array([[0, 1, 2]]), float(np.linalg.norm(base))
    ranking = Ranking(3, 2)
    assert SIZE_PRIOR > 0 and ranking.size_prior == SIZE_PRIOR
    prior = rank_candidates(index, q, qs, qe, rows, ranking, size)
    chosen_by = emb[:, 0] - SIZE_PRIOR * np.log([3.0, 2.0, 1.0]) ** 2
    expect = sorted(np.argsort(-chosen_by, kind="stable")[:2].tolist())
    assert expect == [1, 2]  # the 2x one stays in at mu 0.4 (0.95 - 0.19 > 1 - 0.48)
    assert sorted(prior.rows.tolist()) == expect and 2 == prior.rows[0]  # re-ranked, it leads on size
    for other in (rank_candidates(index, q, qs, qe, rows, ranking),
                  rank_candidates(index, q, qs, qe, rows, replace(ranking, size_prior=0.0), size),
                  rank_candidates(index, q, qs, qe, rows, replace(ranking, size_tau=None), size)):
        assert sorted(other.rows.tolist()) == [0, 1]
    # FAISS is asked for SIZE_POOL times the re-ranked candidates only when the prior will choose
    assert candidate_pool(Ranking(5, 200)) == 200 * SIZE_POOL
    assert candidate_pool(Ranking(5, 200), sized=False) == 200
    assert candidate_pool(Ranking(10, 0)) == 10  # learned only: the cosine order, no prior
    assert candidate_pool(replace(Ranking(5, 200), size_tau=None)) == 200
    assert candidate_pool(Ranking(300, 200)) == 300 * SIZE_POOL
