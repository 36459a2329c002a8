"""Parsing a large /retrieve body: parse_request with and without the collector paused.

Usage: nice .venv/bin/python bench/bench_request_parse.py [--points 100000] [--rounds 7]

One object of --points points sent as a JSON list (~30 bytes a point), parsed by
``service.routes.retrieve.parse_request`` as the server runs it: after ``gc.collect()`` +
``gc.freeze()`` (what the app does once its index is live) and with ~0.5 M live objects of
a loaded process around it. Prints the median ms of the parse with the cyclic collector
paused (the service: bodies >= PAUSE_GC_FROM_BYTES) and left running, interleaved round by
round, the ratio, and the collections counted during one parse of each.
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

import service.routes.retrieve as retrieve  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    pts = ((rng.random((args.points, 3)) - 0.5) * 2).round(5).tolist()
    box = {"center": [1.0, 0.5, 2.0], "extents": [0.8, 1.0, 0.6], "rotation": {"yaw": 0.4, "up": "z"}}
    raw = json.dumps({"objects": [{"points": pts, "box": box}]}).encode()
    del pts
    resident = [{"i": i, "v": [float(i)]} for i in range(250_000)]  # a loaded process's objects
    gc.collect()
    gc.freeze()
    paused_from = retrieve.PAUSE_GC_FROM_BYTES
    ways = {"paused": paused_from, "running": len(raw) + 1}  # the threshold that gives each way
    collections = {}
    for name, threshold in ways.items():  # one parse each, counting the collector's runs
        retrieve.PAUSE_GC_FROM_BYTES = threshold
        before = sum(g["collections"] for g in gc.get_stats())
        retrieve.parse_request(raw)
        collections[name] = sum(g["collections"] for g in gc.get_stats()) - before
    times: dict[str, list[float]] = {name: [] for name in ways}
    for _ in range(args.rounds):
        for name, threshold in ways.items():
            retrieve.PAUSE_GC_FROM_BYTES = threshold
            start = time.perf_counter()
            retrieve.parse_request(raw)
            times[name].append(time.perf_counter() - start)
    retrieve.PAUSE_GC_FROM_BYTES = paused_from
    ms = {name: 1e3 * statistics.median(ts) for name, ts in times.items()}
    print(f"{args.points:,} points as a JSON list, {len(raw) / 1e6:.1f} MB, {len(resident):,} resident "
          f"objects frozen, {args.rounds} rounds")
    for name in ways:
        print(f"collector {name:<8}: parse median {ms[name]:.1f} ms, {collections[name]} collections in one parse")
    print(f"running / paused: {ms['running'] / ms['paused']:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
