"""What the observed-space mask is worth to the teacher: the brute-force proxy's Top1 and category
agreement on synthetic crops with their masks, and with the whole grid counted as observed (what
a real crop gets: ``cadret evaluate-real --teacher``), and so with the CADs' surface shells in place
of their solids (a mask cuts a solid's unseen inside away; a shell lacks it). One line per (mask,
proxy source).

    python bench/teacher_mask.py --cads DIR --scans DIR [--split train] [--voxel-cache DIR]
        [--proxy-cache DIR] [--queries 300]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cads", type=Path, required=True)
    p.add_argument("--scans", type=Path, required=True)
    p.add_argument("--split", choices=("train", "val"), default="val")
    p.add_argument("--voxel-cache", type=Path, default=None)
    p.add_argument("--proxy-cache", type=Path, default=None, help="cache of the CADs' perceptual features")
    p.add_argument("--queries", type=int, default=300, help="crops drawn (seed 0) from the split")
    args = p.parse_args()

    from evaluation.baselines.proxy_retrieval import query_components
    from model.data import load_cad_database, read_ground_truth, read_training_scans
    from model.proxy import ProxyConfig, ProxyObjects
    from model.proxy.similarity import ProxyCache, combine, compute_features

    db = load_cad_database(args.cads, args.voxel_cache, resolution=32)
    config = ProxyConfig()
    cads = ProxyObjects(db.occupancy, db.scale)
    feats = ProxyCache(args.proxy_cache).features(cads, config, "cads") if args.proxy_cache else compute_features(cads, config)
    scans = read_training_scans(args.scans, args.split)
    n = min(args.queries, len(scans))
    idx = np.sort(np.random.default_rng(0).choice(len(scans), n, replace=False))
    truth = read_ground_truth(args.scans)
    keys = [str(scans.object_key[i]) for i in idx]
    print(f"{args.split}: {n} crops, {len(db)} CADs")
    from geometry.overlap import surface_shell

    everything = np.ones_like(scans.mask[idx])
    shells = surface_shell(db.occupancy)
    for name, mask, grids in (("observed mask", scans.mask[idx], db.occupancy),
                              ("obs mask, shells", scans.mask[idx], shells),
                              ("all observed", everything, db.occupancy),
                              ("all obs, shells", everything, shells)):
        geo, percep, _, _ = query_components(scans.occupancy[idx], mask, scans.scale[idx], grids,
                                             db.scale, feats.desc.astype(np.float32), config)
        for source in ("combined", "geometric", "perceptual"):
            top = combine({"geometric": geo, "perceptual": percep}, config, source).argmax(axis=1)
            top1 = np.mean([db.ids[t] in truth.get(k, []) for t, k in zip(top, keys, strict=True)])
            cat = np.mean(db.categories[top] == scans.category[idx])
            print(f"{name:16s} {source:10s} top1 {top1:.3f} cat {cat:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
