"""`cadret index build --engine ray` on a local Ray instance with 1 and then 2 CPUs: the speed-up.

    nice .venv/bin/python bench/bench_scale_ray.py [--count 400] [--work DIR] [--cpus 1 2]

Generates a database of ``--count`` CADs (seed 0) once, then for each CPU count fills a fresh
cache with ``index.ray_build.fill_caches_with_ray`` (Ray Data ``map_batches``: voxelise and
embed) and prints the time Ray took to start and the time of the pass itself (catalog hashing,
voxelising, embedding, cache writes).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--count", type=int, default=400)
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench-ray"))
    ap.add_argument("--cpus", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()

    import ray

    from index.ray_build import fill_caches_with_ray
    from synth.cads import generate_database

    db = args.work / f"db-{args.count}"
    if not (db / "catalog.json").is_file():
        generate_database(db, count=args.count, seed=0, workers=2, force=True)
    rows = []
    for cpus in args.cpus:
        t0 = time.perf_counter()
        ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False, configure_logging=False)
        started = time.perf_counter() - t0
        try:
            cache = args.work / f"cache-{cpus}"
            shutil.rmtree(cache, ignore_errors=True)
            fill = fill_caches_with_ray(db, REPO / "checkpoints" / "default", cache)
        finally:
            ray.shutdown()
        row = {"cpus": cpus, "cads": args.count, "ray_start_s": round(started, 1),
               "fill_s": round(fill.seconds, 1), "voxelized": fill.voxelized, "load": os.getloadavg()[0]}
        rows.append(row)
        print(json.dumps(row), flush=True)
    by_cpus = {r["cpus"]: r["fill_s"] for r in rows}
    if 1 in by_cpus and 2 in by_cpus:
        print(json.dumps({"speedup_1_to_2": round(by_cpus[1] / by_cpus[2], 2)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
