"""Probe (docs/EXPERIMENTS.md, "re-ranking deeper"): re-rank more learned candidates, with the
learned rank as a prior so that a deep candidate must fit better to come first: a candidate's
served score minus ``lam * ln(1 + rank / 100)``, rank its place by best cosine over 4 headings.

Prints Top1 / Top5 / Cat of a scan set (``--scans``), or the real scene's top-1 category, MRR
and top-10 share (``--real``), for N in 200, 400, 800 and lam in 0, 0.01, 0.02, 0.04; N 200 at
lam 0 is the service's default ranking.

    python bench/rerank_prior.py --checkpoint CKPT --cads DB --voxel-cache V --scans DIR --split train
    python bench/rerank_prior.py --checkpoint CKPT [CKPT ...] --cads DB --voxel-cache V --real
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

DEPTHS = (200, 400, 800)
PRIORS = (0.0, 0.01, 0.02, 0.04)


def rankings(encoder, occ, scale, ids, cats, q_occ, q_scale, depth: int = 50) -> dict:
    """(N, lam) -> per query its first ``depth`` rows."""
    from cad_views import headings

    from evaluation.baselines.rerank import database_index
    from index.rerank import COSINE_WEIGHT, Ranking, geometry_scores
    from model.encoder import embed_numpy

    emb = embed_numpy(encoder, occ, scale, device="cpu")
    index = database_index(ids, cats, occ, scale, emb)
    grids, scales = headings(q_occ, q_scale)
    q = embed_numpy(encoder, grids.reshape(-1, *grids.shape[2:]), scales.reshape(-1, 3),
                    device="cpu").reshape(len(grids), grids.shape[1], -1)
    ranking = Ranking(top_k=max(DEPTHS), rerank=max(DEPTHS))
    out = {(n, lam): [] for n in DEPTHS for lam in PRIORS}
    for i in range(len(grids)):
        cos = q[i] @ emb.T
        order = np.argsort(-cos.max(0), kind="stable")
        cand = order[:max(DEPTHS)]
        geo = geometry_scores(index, cand, grids[i], scales[i], ranking)
        score = ((1 - COSINE_WEIGHT) * geo + COSINE_WEIGHT * np.clip(cos[:, cand], 0, 1)).max(0)
        for n in DEPTHS:
            for lam in PRIORS:
                s = score[:n] - lam * np.log1p(np.arange(n) / 100.0)
                top = cand[:n][np.lexsort((cand[:n], -s))]
                out[(n, lam)].append(np.concatenate([top, order[n:n + depth]])[:depth])
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", type=Path, nargs="+", required=True)
    p.add_argument("--cads", type=Path, required=True)
    p.add_argument("--voxel-cache", type=Path, default=None)
    p.add_argument("--scans", type=Path, default=None)
    p.add_argument("--split", choices=("val", "train"), default="val")
    p.add_argument("--real", action="store_true", help="the real scene0000_00's box crops instead of --scans")
    args = p.parse_args()
    import torch

    from model.checkpoint import load_checkpoint

    torch.set_num_threads(1)
    if args.real:
        from evaluation.realcheck import category_grades, default_realdata, scene_queries
        from model.data import load_cad_database

        main_db = load_cad_database(args.cads, args.voxel_cache, resolution=32)
        rd = default_realdata()
        shapenet = load_cad_database(rd / "shapenet-v2", args.voxel_cache, resolution=32)
        ids = list(main_db.ids) + [f"real:{i}" for i in shapenet.ids]
        cats = np.concatenate([main_db.categories, shapenet.categories])
        occ = np.concatenate([main_db.occupancy, shapenet.occupancy])
        scale = np.concatenate([main_db.scale, shapenet.scale])
        queries, _ = scene_queries(rd, 32, "box")
        known = set(cats.tolist())
        scored = [q for q in queries if q.synset in known and q.points > 0]
        for ck in args.checkpoint:
            out = rankings(load_checkpoint(ck).encoder.eval(), occ, scale, ids, cats,
                           np.stack([q.occupancy for q in scored]), np.stack([q.scale for q in scored]))
            for (n, lam), rows in out.items():
                g = [category_grades([str(cats[j]) for j in r], q.synset) for r, q in zip(rows, scored, strict=True)]
                print(f"real {ck} N {n} lam {lam}: top1 {np.mean([x[0] == 1 for x in g]):.3f} "
                      f"MRR {np.mean([1 / x[0] if x[0] else 0 for x in g]):.3f} top-10 share {np.mean([x[1] for x in g]):.3f}",
                      flush=True)
        return 0
    from evaluation.metrics import per_query_metrics, summarize
    from rerank_select import val_benchmark

    args.max_queries, args.query_grids = 0, "crops"
    b = val_benchmark(args)
    out = rankings(load_checkpoint(args.checkpoint[0]).encoder.eval(), b.cad_occupancy, b.cad_scale, b.cad_ids,
                   b.cad_categories, b.query_occupancy, b.query_scale)
    for (n, lam), rows in out.items():
        m = summarize(per_query_metrics(np.stack(rows), b.ground_truth, b.query_categories, b.cad_categories,
                                        b.cad_occupancy), b.query_categories)["metrics"]
        print(f"{args.scans} N {n} lam {lam}: top1 {m['top1']:.3f} top5 {m['top5']:.3f} cat {m['cat']:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
