"""How well does a checkpoint fit its teacher on the scans it trained on, and on others?

Issue #19 asks the student to match the brute-force proxy. This prints, for the train split and
the validation split of one scans folder, the student's Top1 / Top5 against the ground truth,
the teacher's own, and how often the student's top-1 CAD is the teacher's top-1 (and within
the teacher's top 5). A student far better on its training scans than on validation is short
of data; one as bad on both is short of capacity or of the objective.

    python bench/student_fit.py --checkpoint checkpoints/default --cads DIR --scans DIR \
        --proxy-cache DIR --voxel-cache DIR [--proxy-weights 0.5 0.5]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def teacher_and_student(encoder, database, scans_dir, cache, config, split):
    """Returns a split's ``ValidationSet``, the teacher's (Q, C) combined proxy over the whole
    database (float32) and the checkpoint's (Q, E) scan embeddings."""
    from model.data import read_validation
    from model.encoder import embed_numpy
    from model.proxy import combine

    val = read_validation(scans_dir, database, split)
    comps = cache.components(val.scans.proxy_objects(), database.proxy_objects(), config, name=f"P-{split}")
    teacher = combine(comps, config, "combined").astype(np.float32)
    return val, teacher, embed_numpy(encoder, val.scans.occupancy, val.scans.scale, 128, "cpu")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--cads", type=Path, required=True)
    p.add_argument("--scans", type=Path, required=True)
    p.add_argument("--proxy-cache", type=Path, required=True)
    p.add_argument("--voxel-cache", type=Path, default=None)
    p.add_argument("--proxy-weights", type=float, nargs=2, default=(0.5, 0.5), metavar=("PERCEP", "GEO"))
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()

    import torch

    from model.checkpoint import load_checkpoint
    from model.data import load_cad_database
    from model.encoder import embed_numpy
    from model.proxy import ProxyCache, ProxyConfig
    from model.ranking import retrieval_accuracy

    torch.set_num_threads(args.threads)
    encoder = load_checkpoint(args.checkpoint).encoder.eval()
    database = load_cad_database(args.cads, args.voxel_cache)
    cads = embed_numpy(encoder, database.occupancy, database.scale, 128, "cpu")
    config = ProxyConfig(weight_percep=args.proxy_weights[0], weight_geo=args.proxy_weights[1])
    cache = ProxyCache(args.proxy_cache)
    print(f"{args.checkpoint}: {len(database)} CADs, proxy weights {tuple(args.proxy_weights)}")
    for split in ("train", "val"):
        val, teacher, emb = teacher_and_student(encoder, database, args.scans, cache, config, split)
        student = emb @ cads.T
        s, t = retrieval_accuracy(student, val.gt), retrieval_accuracy(teacher, val.gt)
        s_top = student.argmax(axis=1)
        t_top5 = np.argsort(-teacher, axis=1, kind="stable")[:, :5]
        agree1 = float(np.mean(s_top == t_top5[:, 0]))
        agree5 = float(np.mean((t_top5 == s_top[:, None]).any(axis=1)))
        print(f"{split:>5}: {len(val)} scans; student top1 {s['top1']:.3f} top5 {s['top5']:.3f}; teacher top1 "
              f"{t['top1']:.3f} top5 {t['top5']:.3f}; student top-1 = teacher's top-1 {agree1:.3f}, "
              f"in the teacher's top 5 {agree5:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
