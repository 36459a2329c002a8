"""How much of the teacher's ranking can any cosine embedding hold, and which side falls short?

Issue #19's student does not fit its teacher even on its training scans (bench/student_fit.py:
its top-1 is the teacher's on 23% of them). This separates three causes. For one split it fits
vectors directly, with no network, to the teacher's scores over the whole database, by the
training objective (listwise, the same temperatures):

- ``free``: a vector per scan and per CAD, both free, at several dimensions: what the
  cosine-embedding form itself can hold of the teacher (the paper's siamese design);
- ``cads fixed``: the checkpoint's CAD embeddings kept, a free vector per scan: what a perfect
  scan encoder could reach with the CAD side as trained;
- ``scans fixed``: the checkpoint's scan embeddings kept, a free vector per CAD.

``--transfer DIR:SPLIT ...`` then asks whether the CAD side can be mended by itself: the CAD
vectors start at the checkpoint's and are fitted on ``--split``'s scans (their network
embeddings fixed), and the learned stage is scored with them on other scans.

Each fit is scored as the student is: Top1 / Cat against the ground truth, and how often its
top-1 is the teacher's (and within the teacher's top 5).

    python bench/embedding_bound.py --checkpoint checkpoints/default --cads DIR --scans DIR \
        --proxy-cache DIR --voxel-cache DIR [--split train] [--dims 16 32 64 128 256] [--steps 1500] \
        [--transfer SCANS:val OTHER:train ...]
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def fit(teacher, scans=None, cads=None, dim=128, steps=1500, lr=0.02, temperature=0.05,
        target_temperature=0.02, seed=0, init_cads=None):
    """Fits unit vectors (the free sides) so that softmax(S / temperature) matches
    softmax(teacher / target_temperature) row by row (free CAD vectors start at ``init_cads``
    when given); returns the fitted (Q, C) cosine matrix, the final loss and the CAD vectors."""
    import torch

    g = torch.Generator().manual_seed(seed)
    q, c = teacher.shape
    target = torch.softmax(torch.from_numpy(teacher).float() / target_temperature, dim=1)
    fixed_u = None if scans is None else torch.from_numpy(scans).float()
    fixed_v = None if cads is None else torch.from_numpy(cads).float()
    d = dim if fixed_u is None and fixed_v is None else (fixed_u if fixed_u is not None else fixed_v).shape[1]
    u = torch.nn.Parameter(torch.randn(q, d, generator=g)) if fixed_u is None else None
    v = None if fixed_v is not None else torch.nn.Parameter(
        torch.randn(c, d, generator=g) if init_cads is None else torch.from_numpy(init_cads).float().clone())
    opt = torch.optim.Adam([p for p in (u, v) if p is not None], lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)

    def sides():
        uu = fixed_u if u is None else torch.nn.functional.normalize(u, dim=1)
        vv = fixed_v if v is None else torch.nn.functional.normalize(v, dim=1)
        return uu, vv

    for _ in range(steps):
        uu, vv = sides()
        log_q = torch.log_softmax(uu @ vv.T / temperature, dim=1)
        loss = -(target * log_q).sum(dim=1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        uu, vv = sides()
        return (uu @ vv.T).numpy(), float(loss), vv.numpy()


def scores(matrix, teacher, gt, categories):
    """Top1 against the ground truth, Cat (the top-1's category is the first GT CAD's), agreement."""
    from model.ranking import retrieval_accuracy

    s = retrieval_accuracy(matrix, gt)
    top = matrix.argmax(axis=1)
    cat = float(np.mean(categories[top] == categories[gt[:, 0]]))
    t_top5 = np.argsort(-teacher, axis=1, kind="stable")[:, :5]
    return {"top1": round(s["top1"], 3), "cat": round(cat, 3),
            "agree1": round(float(np.mean(top == t_top5[:, 0])), 3),
            "agree5": round(float(np.mean((t_top5 == top[:, None]).any(axis=1))), 3)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--cads", type=Path, required=True)
    p.add_argument("--scans", type=Path, required=True)
    p.add_argument("--proxy-cache", type=Path, required=True)
    p.add_argument("--voxel-cache", type=Path, default=None)
    p.add_argument("--split", default="train")
    p.add_argument("--proxy-weights", type=float, nargs=2, default=(0.5, 0.5), metavar=("PERCEP", "GEO"))
    p.add_argument("--dims", type=int, nargs="+", default=[16, 32, 64, 128, 256])
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--transfer", nargs="+", default=None, metavar="DIR:SPLIT",
                   help="also refit the CAD vectors on --split's scans (from the checkpoint's, its scan "
                        "embeddings fixed) and score the learned stage with them on these scans")
    p.add_argument("--fits", nargs="+", choices=("sides", "free", "none"), default=["sides", "free"],
                   help="sides: cads fixed and scans fixed; free: both free at each of --dims; none: only "
                        "the checkpoint and --transfer")
    p.add_argument("--refit-lr", type=float, nargs="+", default=[0.001, 0.003])
    p.add_argument("--refit-steps", type=int, nargs="+", default=[30, 100])
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()

    import torch
    from student_fit import teacher_and_student

    from model.checkpoint import load_checkpoint
    from model.data import load_cad_database, read_validation
    from model.encoder import embed_numpy
    from model.proxy import ProxyCache, ProxyConfig
    from model.ranking import rank_from_scores, ranked_hits, retrieval_accuracy

    torch.set_num_threads(args.threads)
    encoder = load_checkpoint(args.checkpoint).encoder.eval()
    database = load_cad_database(args.cads, args.voxel_cache)
    config = ProxyConfig(weight_percep=args.proxy_weights[0], weight_geo=args.proxy_weights[1])
    val, teacher, scans = teacher_and_student(encoder, database, args.scans, ProxyCache(args.proxy_cache),
                                              config, args.split)
    cats = np.asarray(database.categories)
    dim = encoder.config.embed_dim
    cads = embed_numpy(encoder, database.occupancy, database.scale, 128, "cpu")
    rows = [("teacher", "-", scores(teacher, teacher, val.gt, cats), None),
            ("checkpoint", dim, scores(scans @ cads.T, teacher, val.gt, cats), None)]
    print(f"{args.checkpoint}, {args.split}: {len(val)} scans x {len(database)} CADs", flush=True)

    def run(name, d, **kw):
        t0 = time.perf_counter()
        m, loss, _ = fit(teacher, dim=d, steps=args.steps, **kw)
        rows.append((name, d, scores(m, teacher, val.gt, cats), round(loss, 4)))
        print(f"  {name:>12} d={d}: {rows[-1][2]} loss {loss:.4f} ({time.perf_counter() - t0:.0f} s)", flush=True)

    for row in rows:
        print(f"  {row[0]:>12} d={row[1]}: {row[2]}", flush=True)
    if args.transfer:
        sets = []
        for spec in args.transfer:
            folder, _, split = spec.rpartition(":")
            other = read_validation(Path(folder), database, split)
            sets.append((spec, other, embed_numpy(encoder, other.scans.occupancy, other.scans.scale, 128, "cpu")))

        def served_side(tag, vectors):
            parts = []
            for spec, other, emb in sets:
                m = emb @ vectors.T
                acc = retrieval_accuracy(m, other.gt)
                cat = float(np.mean(cats[m.argmax(axis=1)] == cats[other.gt[:, 0]]))
                recall = float(ranked_hits(rank_from_scores(m, 200), other.gt).any(axis=1).mean())
                parts.append(f"{spec} ({len(other)}) Top1 {acc['top1']:.3f} Top5 {acc['top5']:.3f} Cat {cat:.3f} "
                             f"recall@200 {recall:.3f}")
            print(f"  {tag}: " + "; ".join(parts), flush=True)

        served_side("checkpoint", cads)
        for lr, steps in itertools.product(args.refit_lr, args.refit_steps):
            _, loss, refit = fit(teacher, scans=scans, steps=steps, lr=lr, init_cads=cads)
            moved = float(np.median(1.0 - (refit * cads).sum(axis=1)))
            fitted = scores(scans @ refit.T, teacher, val.gt, cats)
            served_side(f"CADs refit on {args.split}, lr {lr} x {steps} steps (median 1 - cos to the start "
                        f"{moved:.4f}; {args.split} {fitted})", refit)
    if "sides" in args.fits:
        run("cads fixed", dim, cads=cads)
        run("scans fixed", dim, scans=scans)
    if "free" in args.fits:
        for d in args.dims:
            run("free", d)
    print("\n| fit | dim | Top1 | Cat | top-1 = teacher's | in teacher's top 5 | final loss |")
    print("|---|---|---|---|---|---|---|")
    for name, d, s, loss in rows:
        print(f"| {name} | {d} | {s['top1']:.3f} | {s['cat']:.3f} | {s['agree1']:.3f} | {s['agree5']:.3f} | "
              f"{'-' if loss is None else loss} |")
    if args.json:
        args.json.write_text(json.dumps([{"fit": n, "dim": d, **sc, "loss": lo} for n, d, sc, lo in rows], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
