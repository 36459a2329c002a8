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

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

DEPTHS = (200, 400, 800)
PRIORS = (0.0, 0.01, 0.02, 0.04)


def rankings(encoder, occ, scale, ids, cats, q_occ, q_scale, depth: int = 50, floor_layers: int | None = None) -> dict:
    """(N, lam) -> per query its first ``depth`` rows."""
    from cad_views import headings, rerank_ranking, served_scores

    from evaluation.baselines.rerank import database_index
    from model.encoder import embed_numpy

    emb = embed_numpy(encoder, occ, scale, device="cpu")
    index = database_index(ids, cats, occ, scale, emb)
    grids, scales = headings(q_occ, q_scale)
    q = embed_numpy(encoder, grids.reshape(-1, *grids.shape[2:]), scales.reshape(-1, 3),
                    device="cpu").reshape(len(grids), grids.shape[1], -1)
    ranking = rerank_ranking(max(DEPTHS), floor_layers)
    out = {(n, lam): [] for n in DEPTHS for lam in PRIORS}
    for i in range(len(grids)):
        cos = q[i] @ emb.T
        order = np.argsort(-cos.max(0), kind="stable")
        cand = order[:max(DEPTHS)]
        score = served_scores(index, [], grids[i], scales[i], cos, cand, ranking)
        for n in DEPTHS:
            for lam in PRIORS:
                s = score[:n] - lam * np.log1p(np.arange(n) / 100.0)
                top = cand[:n][np.lexsort((cand[:n], -s))]
                out[(n, lam)].append(np.concatenate([top, order[n:n + depth]])[:depth])
    return out


def main() -> int:
    from cad_views import probe_arguments, real_figures

    args = probe_arguments(__doc__.split("\n\n")[0]).parse_args()
    import torch

    from model.checkpoint import load_checkpoint

    torch.set_num_threads(1)
    if args.real:
        from evaluation.realcheck import (
            category_grades,
            default_realdata,
            real_database,
            scene_queries,
            scored_queries,
        )

        db = real_database(args.cads, default_realdata(), args.voxel_cache)
        scored = scored_queries(scene_queries(default_realdata(), 32, "box")[0], db.categories)
        for ck in args.checkpoint:
            out = rankings(load_checkpoint(ck).encoder.eval(), db.occupancy, db.scale, db.ids, db.categories,
                           np.stack([q.occupancy for q in scored]), np.stack([q.scale for q in scored]),
                           floor_layers=args.floor_layers)
            for (n, lam), rows in out.items():
                g = [category_grades([str(db.categories[j]) for j in r], q.synset) for r, q in zip(rows, scored, strict=True)]
                print(f"real {ck} N {n} lam {lam}: {real_figures(g)}", flush=True)
        return 0
    from rerank_select import val_benchmark

    from evaluation.metrics import per_query_metrics, summarize

    args.max_queries, args.query_grids = 0, "crops"
    b = val_benchmark(args)
    out = rankings(load_checkpoint(args.checkpoint[0]).encoder.eval(), b.cad_occupancy, b.cad_scale, b.cad_ids,
                   b.cad_categories, b.query_occupancy, b.query_scale, floor_layers=args.floor_layers)
    for (n, lam), rows in out.items():
        m = summarize(per_query_metrics(np.stack(rows), b.ground_truth, b.query_categories, b.cad_categories,
                                        b.cad_occupancy), b.query_categories)["metrics"]
        print(f"{args.scans} N {n} lam {lam}: top1 {m['top1']:.3f} top5 {m['top5']:.3f} cat {m['cat']:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
