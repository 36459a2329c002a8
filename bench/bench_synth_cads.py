"""Benchmark of the procedural CAD generator (synth/cads).

Prints: wall time of the default database (3,049 models, 2 workers), the per-model cost
measured on a sample in one process and with 2 workers, and the honest extrapolation to
51,300 models (ShapeNetCore's size) from the 2-worker rate. With --full N it also times a
real run of N models.

    nice .venv/bin/python bench/bench_synth_cads.py [--full 51300] [--repeats 3]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from synth.cads.generate import generate_database


def _time_run(count: int, workers: int, root: Path, seed: int = 0) -> float:
    out = root / f"db-{count}-{workers}-{seed}"
    t0 = time.perf_counter()
    generate_database(out, count, seed=seed, workers=workers)
    dt = time.perf_counter() - t0
    shutil.rmtree(out)
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sample", type=int, default=1000, help="models in the per-model sample")
    ap.add_argument("--full", type=int, default=0, help="also time a real run of this many models")
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-cads-"))
    try:
        one = [_time_run(args.sample, 1, root, s) for s in range(args.repeats)]
        two = [_time_run(args.sample, 2, root, s) for s in range(args.repeats)]
        default = [_time_run(3049, 2, root, s) for s in range(args.repeats)]
        m1, m2, md = statistics.median(one), statistics.median(two), statistics.median(default)
        print(f"sample {args.sample} models, 1 worker : median {m1:.2f} s ({1000 * m1 / args.sample:.2f} ms/model)")
        print(f"sample {args.sample} models, 2 workers: median {m2:.2f} s ({1000 * m2 / args.sample:.2f} ms/model), "
              f"speed-up x{m1 / m2:.2f}")
        print(f"default database 3049 models, 2 workers: median {md:.2f} s over {args.repeats} runs "
              f"(budget 120 s: {120 / md:.1f}x headroom)")
        est = md / 3049 * 51300
        print(f"extrapolated 51300 models, 2 workers: {est:.0f} s = {est / 60:.1f} min (budget 30 min)")
        if args.full:
            full = _time_run(args.full, 2, root)
            print(f"real run {args.full} models, 2 workers: {full:.1f} s = {full / 60:.1f} min")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
