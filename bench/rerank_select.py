"""Chooses the re-ranking pipeline's settings on the VALIDATION split (the test split is never
read here): the grid overlap, the proportion width tau, N, and whether a CAD's heading is chosen
by re-rank score or by cosine. Prints Top1 / Top5 / Cat / recall@N of each variant, one line
each, all on the same queries and database.

    python bench/rerank_select.py --checkpoint checkpoints/default --cads DIR --scans DIR \
        [--voxel-cache DIR] [--max-queries N]

A variant is a (headings, rerank, overlap, tau, heading_by) tuple; heading_by "cosine" takes the
heading of the best cosine and re-scores only it (what the issue asks to compare).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def val_benchmark(args):
    from evaluation.benchmark import check_inputs, load_benchmark, split_benchmark, subset_queries

    bench = split_benchmark(load_benchmark(check_inputs(args.cads, args.scans), args.voxel_cache), args.split)
    if args.max_queries and args.max_queries < bench.num_queries:
        bench = subset_queries(bench, args.max_queries, seed=0)
    if args.objects != "all":  # the scanned objects of one source: fresh draws, or altered database CADs
        from readers.ground_truth import read_ground_truth

        source = read_ground_truth(Path(args.scans) / "evaluation.json")
        rows = np.array([i for i, k in enumerate(bench.queries.object_key)
                         if (source[str(k)].source == "fresh") == (args.objects == "fresh")], dtype=int)
        bench = replace(bench, queries=bench.queries.subset(rows), ground_truth=[bench.ground_truth[i] for i in rows])
    if args.query_grids == "raw-vertices":
        bench = replace(bench, queries=replace(bench.queries, occupancy=raw_vertex_grids(bench.queries, args.scans)))
    return bench


def raw_vertex_grids(crops, scans: Path) -> np.ndarray:
    """The crops' grids as a points query would make them: the vertices of each scene's fused
    mesh voxelised in the object's box (sparser than the training crops' sampled surfaces)."""
    from geometry import OrientedBox, voxelize_crop
    from readers.ply import read_ply

    vertices: dict[str, np.ndarray] = {}
    grids = np.zeros_like(crops.occupancy)
    for i, key in enumerate(crops.object_key):
        scene = str(key).split(":")[0]
        if scene not in vertices:
            vertices[scene] = read_ply(Path(scans) / "scans" / scene / f"{scene}_vh_clean_2.ply").points
        box = OrientedBox.from_matrix(crops.box_center[i], crops.box_extents[i], crops.box_rotation[i])
        grids[i] = voxelize_crop(vertices[scene], box).occupancy
    return grids


def shift_grid(grid: np.ndarray, dx: int, dz: int) -> np.ndarray:
    """The (R, R, R) grid moved by dx voxels in X and dz in Z, zero-filled (``model.train.shift_grids``)."""
    import torch

    from model.train import shift_grids

    return shift_grids(torch.from_numpy(grid[None]), (dx, 0, dz))[0].numpy()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--cads", type=Path, required=True)
    p.add_argument("--scans", type=Path, required=True)
    p.add_argument("--voxel-cache", type=Path, default=None)
    p.add_argument("--max-queries", type=int, default=0)
    p.add_argument("--query-grids", choices=("crops", "raw-vertices"), default="crops",
                   help="raw-vertices: the queries as points queries of the scenes' mesh vertices")
    p.add_argument("--split", choices=("val", "train"), default="val",
                   help="train: a scan set the checkpoint was not trained on gives more queries")
    p.add_argument("--variants", default="default", choices=("default", "headings", "scale", "checkpoint", "nosize", "coarse", "shell", "shell-settings", "tolerant", "align", "n", "n400", "pool", "boxes2", "oracle", "quota", "box-search", "shift", "excess", "floor", "size", "prior", "prior2", "prior-settings", "prior-blend"),
                   help="default: the grid of the first selection; headings: 4-heading variants")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--objects", choices=("all", "fresh", "altered"), default="all",
                   help="only the queries of fresh procedural objects, or of altered database CADs")
    p.add_argument("--floor-layers", type=int, default=None,
                   help="the bottom layers every variant's overlap leaves out (default: the service's; 0: every layer)")
    p.add_argument("--query-precision", choices=("float32", "bfloat16"), default="float32",
                   help="the queries' encoder as the service runs it (service.serving_index.query_encoder); "
                   "the CADs stay float32, as the index build embeds them")
    p.add_argument("--tta", choices=("none", "mirror"), default="none",
                   help="mirror: a test-time ensemble, each side also embedded mirrored in X (the front and up stay); "
                   "the cosine is the mean of the plain and the mirrored pair's")
    p.add_argument("--ensemble", type=Path, default=None,
                   help="a second checkpoint; the cosine is the mean of the two networks' (a capacity diagnostic)")
    args = p.parse_args()

    import torch

    from evaluation.baselines.rerank import database_index
    from evaluation.metrics import per_query_metrics, rank_from_scores, summarize
    from geometry.overlap import turn_grid, turn_scale
    from index.rerank import (
        BOX_SCALES,
        BOX_SEARCH,
        EXCESS,
        FLOOR_LAYERS,
        HEADING_TURNS,
        SIZE_POOL,
        SIZE_PRIOR,
        SIZE_TAU,
        Ranking,
        box_size,
        candidate_scores,
        rank_candidates,
    )
    from model.checkpoint import load_checkpoint
    from model.encoder import embed_numpy

    torch.set_num_threads(args.threads)
    bench = val_benchmark(args)
    encoder = load_checkpoint(args.checkpoint).encoder.eval()
    encoders = [encoder] + ([load_checkpoint(args.ensemble).encoder.eval()] if args.ensemble else [])

    def embed_views(nets, grids, scales):
        """Unit embeddings whose inner product is the mean cosine over networks and views."""
        parts = [embed_numpy(n, g, scales, batch_size=64, device="cpu") for n in nets  # each part unit-norm
                 for g in ([grids] + ([np.ascontiguousarray(grids[:, ::-1])] if args.tta == "mirror" else []))]
        return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1) / np.sqrt(len(parts))

    cads = embed_views(encoders, bench.cad_occupancy, bench.cad_scale)
    index = database_index(bench.cad_ids, bench.cad_categories, bench.cad_occupancy, bench.cad_scale, cads,
                           bench.cad_metric_extents)
    print(f"{args.split}: {bench.num_queries} queries, {bench.num_cads} CADs, {args.checkpoint}"
          f"{' + ' + str(args.ensemble) if args.ensemble else ''}, tta {args.tta}")

    # every query under 4 headings, embedded once
    occ, scl = bench.query_occupancy, bench.query_scale
    grids = np.stack([[turn_grid(g, k) for k in range(4)] for g in occ])  # (Q, 4, R, R, R)
    scales = np.stack([[turn_scale(s, k) for k in range(4)] for s in scl]).astype(np.float32)
    from service.serving_index import query_encoder

    queries = encoder if args.query_precision == "float32" else query_encoder(encoder, args.query_precision)
    emb = embed_views([queries] + encoders[1:], grids.reshape(-1, *occ.shape[1:]),
                      scales.reshape(-1, 3)).reshape(len(occ), 4, -1)
    all_cos = np.einsum("qhe,ce->qhc", emb, index.embeddings)  # (Q, 4, C)
    gt_sets = [set(g) for g in bench.ground_truth]
    sizes = [box_size(d) for d in bench.query_sizes]  # each query box's real size, None outside the range

    # coarse 16^3 grids (OR-pooled 2x2x2) of every CAD and query heading: a geometric candidate source
    def coarse(g):
        r = g.shape[-1] // 2
        return g.reshape(*g.shape[:-3], r, 2, r, 2, r, 2).any(axis=(-5, -3, -1)).reshape(*g.shape[:-3], -1)
    cad_coarse = coarse(bench.cad_occupancy).astype(np.float32)  # (C, 4096)
    cad_coarse_n = cad_coarse.sum(axis=1)

    def coarse_rows(i, turns, n, tau):
        q = coarse(grids[i, turns]).astype(np.float32)  # (H, 4096)
        inter = q @ cad_coarse.T
        iou = inter / np.maximum(q.sum(1, keepdims=True) + cad_coarse_n[None] - inter, 1)
        d = ((scales[i, turns][:, None, :] - index.scales[None]) ** 2).sum(-1)
        return np.argsort(-(iou * np.exp(-d / tau**2)), axis=1, kind="stable")[:, :n]

    def evaluate(headings, rerank, overlap="iou", tau=0.2, heading_by="geometry", blend=0.0, extra_scale=0,
                 extra_coarse=0, boxes=None, oracle=False, quota=False, shifts=None, excess=EXCESS,
                 floor=None, size_tau=SIZE_TAU, prior=None, pool=None):
        floor = (FLOOR_LAYERS if args.floor_layers is None else args.floor_layers) if floor is None else floor
        prior = SIZE_PRIOR if prior is None else prior  # the service's candidate choice unless a variant says
        pool = (SIZE_POOL if prior > 0 and rerank > 0 else 1) if pool is None else pool
        turns = list(HEADING_TURNS[headings])
        ranking = Ranking(top_k=max(rerank, 5), rerank=rerank + (extra_scale + extra_coarse) * len(turns),
                          overlap=overlap, scale_tau=tau, cosine_weight=blend,
                          heading_by="cosine" if heading_by == "cosine" else "score",
                          box_scales=BOX_SCALES if boxes is None else tuple(tuple(b) for b in boxes), excess=excess,
                          floor_layers=floor, size_tau=size_tau, size_prior=prior)
        scores = np.empty((bench.num_queries, bench.num_cads), dtype=np.float32)
        recall = []
        t0 = time.perf_counter()
        for i in range(bench.num_queries):
            cos = all_cos[i, turns]  # (H, C)
            best = cos.max(axis=0)
            n = max(rerank, 5)
            # the n the service would re-rank, had FAISS returned the whole database
            chosen_by = candidate_scores(best, sizes[i], index.metric_sizes, ranking) if rerank > 0 else best
            top = np.argsort(-chosen_by, kind="stable")[:n]
            recall.append(bool(gt_sets[i] & set(top.tolist())))
            rows = np.argsort(-cos, axis=1, kind="stable")[:, :n * pool]
            if quota:  # each heading's own best N / H, not the N best cosines over all headings
                rows = rows[:, : n // len(turns)]
            if extra_coarse:  # the best CADs by coarse-grid overlap, per heading
                rows = np.concatenate([rows, coarse_rows(i, turns, extra_coarse, tau)], axis=1)
            if extra_scale:  # the CADs of the nearest box proportions, per heading
                d = ((scales[i, turns][:, None, :] - index.scales[None]) ** 2).sum(-1)  # (H, C)
                rows = np.concatenate([rows, np.argsort(d, axis=1, kind="stable")[:, :extra_scale]], axis=1)
            if oracle:  # the ground truth forced into the N re-ranked candidates: a learned stage of recall 1
                cand = np.unique(rows[rows >= 0])
                keep = cand[np.lexsort((cand, -cos[:, cand].max(axis=0)))][:rerank]  # what the re-ranker keeps
                kept = set(keep.tolist())
                missing = [g for g in bench.ground_truth[i] if g not in kept]
                if missing:
                    keep[len(keep) - len(missing):] = missing
                rows = np.tile(keep, (len(turns), 1))
            g, sc, e = grids[i, turns], scales[i, turns], emb[i, turns]
            if shifts:  # each heading also re-ranked with its grid moved (x, z) voxels: a box off-centre
                g = np.stack([shift_grid(h, dx, dz) for h in g for dx, dz in shifts])
                sc, e = np.repeat(sc, len(shifts), axis=0), np.repeat(e, len(shifts), axis=0)
                rows = np.repeat(rows, len(shifts), axis=0)
            ranked = rank_candidates(index, g, sc, e, rows, ranking, sizes[i])
            row_scores = best.copy()
            row_scores[ranked.rows] = 2.0 + ranked.score
            scores[i] = row_scores
        ranked_all = rank_from_scores(scores)
        per_q = per_query_metrics(ranked_all, bench.ground_truth, bench.query_categories,
                                  bench.cad_categories, bench.cad_occupancy)
        m = summarize(per_q, bench.query_categories)["metrics"]
        ms = (time.perf_counter() - t0) / bench.num_queries * 1e3
        print(f"{'oracle ' if oracle else ''}{'quota ' if quota else ''}headings {headings} rerank {rerank:>3} overlap {overlap:>8} tau {tau:<4} heading_by "
              f"{heading_by:>8} blend {blend:<4} boxes {len(ranking.box_scales)} excess {excess} floor {floor} size {size_tau} prior {prior} pool {pool}: top1 {m['top1']:.3f} top5 {m['top5']:.3f} "
              f"cat {m['cat']:.3f} recall@{max(rerank, 5)} {np.mean(recall):.3f} ({ms:.1f} ms/query)",
              flush=True)

    from geometry.overlap import pack_grids, popcounts

    def solid_grids():  # the index holds shells: compare with the CADs' solid grids
        index.grids = pack_grids(bench.cad_occupancy)
        index.grid_counts = popcounts(index.grids)

    served = dict(headings=4, rerank=200, overlap="iou", tau=0.2, blend=0.1)
    variants = {
        "default": [dict(headings=1, rerank=0), dict(headings=4, rerank=0)]
        + [dict(headings=1, rerank=100, overlap=o, tau=t) for o in ("iou", "coverage") for t in (0.0, 0.1, 0.2, 0.4)]
        + [dict(headings=4, rerank=100, overlap="iou", tau=0.2),
           dict(headings=4, rerank=100, overlap="iou", tau=0.2, heading_by="cosine")]
        + [dict(headings=4, rerank=n, overlap="iou", tau=0.2) for n in (50, 200, 400)]
        + [dict(headings=4, rerank=100, overlap="iou", tau=0.2, blend=b) for b in (0.25, 0.5)],
        "headings": [dict(headings=1, rerank=100, overlap="iou", tau=0.2)]
        + [dict(headings=4, rerank=n, overlap="iou", tau=0.2, blend=b) for n in (100, 200, 400) for b in (0.0, 0.1, 0.25)]
        + [dict(headings=4, rerank=100, overlap="iou", tau=t, blend=0.25) for t in (0.15, 0.3)],
        "scale": [served, dict(served, extra_scale=50), dict(served, extra_scale=200)],
        "coarse": [served, dict(served, extra_coarse=50), dict(served, extra_coarse=200),
                   dict(served, rerank=0, extra_coarse=100)],
        "checkpoint": [dict(headings=1, rerank=0), dict(served, headings=1), served],
        # a database whose CADs mostly have no real size (ShapeNet): the served pipeline without it too
        "nosize": [dict(headings=1, rerank=0), dict(served, size_tau=None, prior=0.0), served],
        "shell": [served, dict(served, headings=1), solid_grids, served, dict(served, headings=1)],
        "align": [served, dict(served, boxes=BOX_SEARCH[4]),
                  dict(served, boxes=[(sx, 1, sz) for sx in (0.9, 1.0) for sz in (0.9, 1.0)]),
                  dict(served, boxes=[(sx, 1, sz) for sx in (0.88, 0.94, 1.0) for sz in (0.88, 0.94, 1.0)]),
                  dict(served, boxes=[(s, 1, s) for s in (0.88, 0.94, 1.0)])],
        "n": [dict(served, rerank=n, blend=b) for n in (200, 400, 800) for b in (0.1, 0.0)],
        "n400": [served, dict(served, rerank=400, blend=0.0), dict(served, rerank=400, blend=0.0, boxes=BOX_SEARCH[4])],
        "boxes2": [served, dict(served, boxes=BOX_SEARCH[4]),
                   dict(served, boxes=[(sx, 1, sz) for sx in (0.94, 1.0, 1.06) for sz in (0.94, 1.0, 1.06)])],
        "oracle": [served, dict(served, oracle=True), dict(served, headings=1), dict(served, headings=1, oracle=True),
                   dict(served, rerank=bench.num_cads)],
        "box-search": [served, dict(served, boxes=BOX_SEARCH[4])],
        "shift": [dict(served, shifts=[(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)]),
                  dict(served, boxes=BOX_SEARCH[4], shifts=[(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)])],
        "excess": [dict(served, excess=w) for w in (1.0, 0.75, 0.5, 0.35, 0.25, 0.0)],
        "floor": [dict(served, floor=n) for n in (0, 2, 3, 4)],
        "size": [dict(served, size_tau=t, prior=0.0) for t in (None, 2.0, 1.5, 1.0, 0.7, 0.5)],
        "prior": [dict(served, size_tau=1.0, prior=mu, pool=p) for mu, p in
                  ((0.0, 1), (0.05, 2), (0.1, 2), (0.2, 2), (0.4, 2), (0.2, 4))],
        "prior-settings": [served] + [dict(served, size_tau=t) for t in (2.0, 1.5, 0.7)]
        + [dict(served, rerank=n) for n in (100, 400)],
        "prior-blend": [dict(served, blend=b) for b in (0.05, 0.2, 0.3)],
        "prior2": [dict(served, size_tau=1.0, prior=mu, pool=p) for mu, p in ((0.4, 1), (0.8, 2), (1.6, 2))]
        + [dict(served, headings=1, size_tau=1.0, prior=mu, pool=p) for mu, p in ((0.0, 1), (0.4, 1), (0.4, 2))],
        "quota": [served, dict(served, quota=True), dict(served, rerank=400, quota=True)],
        "pool": [dict(served, rerank=n, blend=b) for n, b in ((200, 0.1), (400, 0.0), (400, 0.1), (200, 0.0))],
        "tolerant": [served, dict(served, overlap="tolerant"), dict(served, overlap="tolerant", tau=0.3),
                     dict(served, overlap="tolerant", blend=0.25)],
        "shell-settings": [dict(served, tau=t, blend=b, rerank=n)
                           for t, b, n in ((0.2, 0.0, 200), (0.2, 0.25, 200), (0.15, 0.1, 200), (0.3, 0.1, 200),
                                           (0.2, 0.1, 100))],
    }
    for step in variants[args.variants]:
        if callable(step):
            step()
        else:
            evaluate(**step)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
