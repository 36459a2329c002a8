"""Probe (docs/EXPERIMENTS.md, "partial views of the CADs in the learned stage"): does the learned
stage find more of the right CADs if each CAD is also embedded as the partial surfaces a scanner
would see of it? A scan shows about half of an object; the index embeds whole solids.

Each CAD's surface shell is seen from V azimuths (each view the union of what an orthographic
camera sees from the azimuth and +-spread degrees, at an elevation), every view embedded by the
same network. A candidate's learned score is the whole CAD's cosine, the best view's, their max
or their mean (best heading of 4); the served re-ranker then re-scores the 200 best as the
service does. ``--refit`` also puts each view in the box of its own voxels (what a box fitted to
the scanned points gives) and re-ranks against the views too. ``--real`` runs the real scene
(``evaluation.realcheck.scene_queries``, box crops) instead of a scan set.

    python bench/cad_views.py --checkpoint checkpoints/default --cads DB --voxel-cache V --scans DIR --split train [--refit]
    python bench/cad_views.py --checkpoint CKPT [CKPT ...] --cads DB --voxel-cache V --real
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

SUB = np.array([[dx, dy, dz] for dx in (0.25, 0.75) for dy in (0.25, 0.75) for dz in (0.25, 0.75)])


def refit_view(view: np.ndarray, scale: np.ndarray, padding: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """The view's voxels (8 samples each) in the axis-aligned box of themselves, and that box's proportions."""
    r = view.shape[0]
    inner = r - 2 * padding
    idx = np.argwhere(view)
    if len(idx) < 4:
        return view, scale
    lo, hi = idx.min(0).astype(float), idx.max(0).astype(float) + 1
    pts = (idx[:, None, :] + SUB[None]).reshape(-1, 3)
    q = np.clip(np.floor((pts - lo) / (hi - lo) * inner + padding).astype(int), 0, r - 1)
    out = np.zeros_like(view)
    out[q[:, 0], q[:, 1], q[:, 2]] = True
    s = np.asarray(scale, float) * (hi - lo) / inner
    return out, (s / np.linalg.norm(s)).astype(np.float32)


def all_views(occupancy, scale, args):
    from geometry.overlap import surface_shell
    from geometry.visibility import partial_views

    az = [float(a) for a in args.azimuths.split(",")]
    views, scales = [], []
    for shell, s in zip(surface_shell(occupancy), scale, strict=True):
        vs = partial_views(shell, az, args.spread, args.elevation)
        fitted = [refit_view(v, s) if args.refit else (v, s) for v in vs]
        views.append(np.stack([f[0] for f in fitted]))
        scales.append(np.stack([f[1] for f in fitted]))
    return np.stack(views), np.stack(scales).astype(np.float32)


def headings(occ, scl):
    from geometry.overlap import turn_grid, turn_scale

    grids = np.stack([[turn_grid(g, k) for k in range(4)] for g in occ])
    scales = np.stack([[turn_scale(s, k) for k in range(4)] for s in scl]).astype(np.float32)
    return grids, scales


def embed_all(encoder, occ, scale, views, vscale, qgrids, qscales):
    from model.encoder import embed_numpy

    c, v = views.shape[:2]
    whole = embed_numpy(encoder, occ, scale, batch_size=64, device="cpu")
    vemb = embed_numpy(encoder, views.reshape(c * v, *views.shape[2:]), vscale.reshape(-1, 3),
                       batch_size=64, device="cpu").reshape(c, v, -1)
    q = embed_numpy(encoder, qgrids.reshape(-1, *qgrids.shape[2:]), qscales.reshape(-1, 3), batch_size=64,
                    device="cpu").reshape(len(qgrids), qgrids.shape[1], -1)
    cw = np.einsum("qhe,ce->qhc", q, whole)
    cv = np.einsum("qhe,cve->qhcv", q, vemb).max(-1)
    return whole, vemb, q, {"whole": cw, "views": cv, "max": np.maximum(cw, cv), "mean": (cw + cv) / 2}


def served_scores(index, vindex, grids, scales, cos, cand, ranking, geometry="whole"):
    """One query's served scores of the candidate rows ``cand``: (1 - w) geometry + w cosine at
    its best heading, as ``index.rerank.rank_candidates`` scores them; ``geometry`` "whole"
    against the CAD, "max" the best of the CAD and its views (``vindex``)."""
    from index.rerank import COSINE_WEIGHT, geometry_scores

    geo = geometry_scores(index, cand, grids, scales, ranking)
    if geometry == "max":
        geo = np.maximum(geo, np.max([geometry_scores(v, cand, grids, scales, ranking) for v in vindex], axis=0))
    return ((1 - COSINE_WEIGHT) * geo + COSINE_WEIGHT * np.clip(cos[:, cand], 0, 1)).max(0)


def rerank_ranking(rerank, floor_layers=None):
    """The ``index.rerank.Ranking`` the probes re-score ``rerank`` candidates with."""
    from index.rerank import FLOOR_LAYERS, Ranking

    return Ranking(top_k=rerank, rerank=rerank, floor_layers=FLOOR_LAYERS if floor_layers is None else floor_layers)


def served_rows(index, vindex, grids, scales, cos, rerank, geometry, floor_layers=None):
    """Per query the ranked rows: the ``rerank`` best CADs by the learned score (best heading),
    re-scored as the service does (``served_scores``); then the rest by the learned score."""
    ranking = rerank_ranking(rerank, floor_layers)
    out = []
    for i in range(len(grids)):
        best = cos[i].max(0)
        cand = np.argsort(-best, kind="stable")[:rerank]
        s = best.copy()
        s[cand] = 2 + served_scores(index, vindex, grids[i], scales[i], cos[i], cand, ranking, geometry)
        out.append(s)
    return np.stack(out)


def synthetic(args, encoder):
    import torch
    from rerank_select import val_benchmark

    from evaluation.baselines.rerank import database_index
    from evaluation.metrics import per_query_metrics, rank_from_scores, summarize

    torch.set_num_threads(1)
    args.max_queries, args.query_grids = 0, "crops"
    bench = val_benchmark(args)
    views, vscale = all_views(bench.cad_occupancy, bench.cad_scale, args)
    grids, scales = headings(bench.query_occupancy, bench.query_scale)
    whole, vemb, _, cos = embed_all(encoder, bench.cad_occupancy, bench.cad_scale, views, vscale, grids, scales)
    index = database_index(bench.cad_ids, bench.cad_categories, bench.cad_occupancy, bench.cad_scale, whole)
    vindex = [database_index(bench.cad_ids, bench.cad_categories, views[:, v], vscale[:, v], vemb[:, v])
              for v in range(views.shape[1])]
    gt = [set(g) for g in bench.ground_truth]
    print(f"{bench.num_queries} queries of {args.scans}, {bench.num_cads} CADs, {views.shape[1]} views "
          f"(azimuths {args.azimuths}, spread {args.spread}, elevation {args.elevation}, refit {args.refit}); "
          f"a view holds {views.sum() / (views.shape[1] * max(1, views.any(1).sum())):.2f} of the voxels all views see")

    def metrics(scores):
        per_q = per_query_metrics(rank_from_scores(scores), bench.ground_truth, bench.query_categories,
                                  bench.cad_categories, bench.cad_occupancy)
        return summarize(per_q, bench.query_categories)["metrics"]

    for name in ("whole", "views", "max", "mean"):
        best = cos[name].max(1)
        order = np.argsort(-best, axis=1, kind="stable")
        rec = {n: np.mean([bool(gt[i] & set(order[i, :n].tolist())) for i in range(len(gt))]) for n in (100, 200)}
        ml = metrics(best)
        line = (f"learned {name:5s}: top1 {ml['top1']:.3f} top5 {ml['top5']:.3f} cat {ml['cat']:.3f} "
                f"recall@100 {rec[100]:.3f} recall@200 {rec[200]:.3f}")
        for geometry in ("whole", "max") if args.refit else ("whole",):
            m = metrics(served_rows(index, vindex, grids, scales, cos[name], 200, geometry, args.floor_layers))
            line += f" | served (re-rank vs {geometry}) top1 {m['top1']:.3f} top5 {m['top5']:.3f} cat {m['cat']:.3f}"
        print(line, flush=True)


def real(args, checkpoints):
    import torch

    from evaluation.baselines.rerank import database_index
    from evaluation.realcheck import (
        category_grades,
        default_realdata,
        real_database,
        scene_queries,
        scored_queries,
    )
    from model.checkpoint import load_checkpoint

    torch.set_num_threads(1)
    db = real_database(args.cads, default_realdata(), args.voxel_cache)
    ids, cats, occ, scale = db.ids, db.categories, db.occupancy, db.scale
    views, vscale = all_views(occ, scale, args)
    scored = scored_queries(scene_queries(default_realdata(), 32, "box")[0], cats)
    grids, scales = headings(np.stack([q.occupancy for q in scored]), np.stack([q.scale for q in scored]))
    for ck in checkpoints:
        encoder = load_checkpoint(ck).encoder.eval()
        whole, _, _, cos = embed_all(encoder, occ, scale, views, vscale, grids, scales)
        index = database_index(ids, cats, occ, scale, whole)
        for name in ("whole", "mean"):
            ranked = np.argsort(-served_rows(index, [], grids, scales, cos[name], 200, "whole", args.floor_layers), axis=1, kind="stable")
            grades = [category_grades([str(cats[j]) for j in ranked[i, :50]], q.synset) for i, q in enumerate(scored)]
            print(f"real {ck} learned {name}: {real_figures(grades)}", flush=True)


def real_figures(grades) -> str:
    """Top-1 category agreement, MRR and top-10 share of ``evaluation.realcheck.category_grades`` rows."""
    return (f"top1 {np.mean([g[0] == 1 for g in grades]):.3f} MRR {np.mean([1 / g[0] if g[0] else 0 for g in grades]):.3f} "
            f"top-10 share {np.mean([g[1] for g in grades]):.3f}")


def probe_arguments(description: str) -> argparse.ArgumentParser:
    """The options every probe of this kind takes: checkpoints, the database, a scan set or the real scene."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--checkpoint", type=Path, nargs="+", required=True)
    p.add_argument("--cads", type=Path, required=True)
    p.add_argument("--voxel-cache", type=Path, default=None)
    p.add_argument("--scans", type=Path, default=None)
    p.add_argument("--split", choices=("val", "train"), default="val")
    p.add_argument("--real", action="store_true", help="the real scene0000_00's box crops instead of --scans")
    p.add_argument("--floor-layers", type=int, default=None,
                   help="the bottom layers the re-rank overlap leaves out (default: the service's; 0: every layer)")
    return p


def main() -> int:
    p = probe_arguments(__doc__.split("\n\n")[0])
    p.add_argument("--azimuths", default="0,90,180,270")
    p.add_argument("--spread", type=float, default=40.0)
    p.add_argument("--elevation", type=float, default=30.0)
    p.add_argument("--refit", action="store_true", help="each view in the box of its own voxels")
    args = p.parse_args()
    from model.checkpoint import load_checkpoint

    if args.real:
        real(args, args.checkpoint)
    else:
        synthetic(args, load_checkpoint(args.checkpoint[0]).encoder.eval())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
