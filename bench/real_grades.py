"""Compares training arms on the real scene by the graded figures of `cadret evaluate-real`.

Each arm is one or more report JSONs (one per seed). Per arm: top-1 / top-5 category agreement,
the MRR of the first CAD of the right category and the category's share of the top 10, each the
mean over the arm's seeds. Against the reference arm (the first): the difference of each figure
with a 90% interval from a paired bootstrap over the scored instances (each instance's figure
averaged over the arm's seeds first), since 20 instances, not the seeds, are what limit the scene.

    PYTHONPATH=. python bench/real_grades.py --arm BASE450 a.json b.json --arm REFIT25 c.json d.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def instance_figures(report: dict) -> dict[int, np.ndarray]:
    """Returns ``object_id -> (top1, top5, reciprocal rank, top-10 share)`` of a report's scored instances."""
    out = {}
    for r in report["instances"]:
        if not r["scored"]:
            continue
        rank = r.get("category_rank")
        out[r["object_id"]] = np.array([r["top5_synsets"][0] == r["synset"], r["synset"] in r["top5_synsets"],
                                        1.0 / rank if rank else 0.0, r.get("top10_category_share", np.nan)], float)
    return out


def arm_matrix(paths: list[str]) -> tuple[list[int], np.ndarray]:
    """Returns the instance ids and the (instances, figures) means over an arm's reports."""
    per = [instance_figures(json.loads(Path(p).read_text(encoding="utf-8"))) for p in paths]
    ids = sorted(per[0])
    if any(sorted(p) != ids for p in per):
        raise SystemExit("the reports of an arm score different instances")
    return ids, np.mean([[p[i] for i in ids] for p in per], axis=0)


def paired_interval(a: np.ndarray, b: np.ndarray, draws: int = 10000, seed: int = 0) -> tuple[float, float]:
    """Returns the 5th and 95th percentiles of mean(b - a) over instance resamplings."""
    rng = np.random.default_rng(seed)
    d = b - a
    idx = rng.integers(0, len(d), size=(draws, len(d)))
    means = d[idx].mean(axis=1)
    return float(np.percentile(means, 5)), float(np.percentile(means, 95))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arm", nargs="+", action="append", required=True, metavar=("NAME", "JSON"),
                   help="an arm's name and its report JSONs (one per seed); the first arm is the reference")
    args = p.parse_args(argv)
    arms = [(a[0], a[1:]) for a in args.arm]
    if any(not paths for _, paths in arms):
        raise SystemExit("each --arm needs a name and at least one JSON")
    ref_ids, ref = arm_matrix(arms[0][1])
    print("| arm (seeds) | top-1 | top-5 | MRR | top-10 share | vs " + arms[0][0] + ": top-1, MRR, top-10 share (90% paired bootstrap) |")
    print("|---|---|---|---|---|---|")
    for name, paths in arms:
        ids, m = arm_matrix(paths)
        if ids != ref_ids:
            raise SystemExit(f"{name}: scores other instances than {arms[0][0]}")
        means = m.mean(axis=0)
        vs = "-"
        if name != arms[0][0]:
            parts = []
            for j in (0, 2, 3):
                lo, hi = paired_interval(ref[:, j], m[:, j])
                parts.append(f"{means[j] - ref[:, j].mean():+.3f} [{lo:+.3f}, {hi:+.3f}]")
            vs = ", ".join(parts)
        print(f"| {name} ({len(paths)}) | {means[0]:.3f} | {means[1]:.3f} | {means[2]:.3f} | {means[3]:.3f} | {vs} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
