"""Does one client sending large bodies stall everyone? /health/live latency while another
client posts 24 MB /retrieve bodies (points as a JSON list), against an idle server.

    .venv/bin/python bench/bench_loop_free.py [--seconds 20] [--kind points|indices]
        [--cache DIR] [--cads DIR] [--repo DIR]

Runs a real `cadret serve` (one process) from ``--repo`` (default this checkout; another
checkout's folder measures before/after) on the embedded default (or ``--cads``, with
CADRET_CACHE_DIR / ``--cache``) and prints /health/live p50 / p99 idle and under the load, and
the large requests' own p50. ``--kind indices`` sends 1M sparse voxel indices (11 MB) instead.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.serving import free_port, stop_server, wait_ready  # noqa: E402


def live_latencies(base: str, seconds: float) -> list[float]:
    out = []
    with httpx.Client(base_url=base, timeout=30) as c:
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            t = time.perf_counter()
            c.get("/health/live")
            out.append(time.perf_counter() - t)
            time.sleep(0.01)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--cads", type=Path, default=None, help="CADRET_CAD_ROOT (default: the embedded database)")
    ap.add_argument("--repo", type=Path, default=REPO, help="the checkout whose server runs")
    ap.add_argument("--kind", choices=("points", "indices"), default="points")
    args = ap.parse_args()
    env = dict(os.environ, CADRET_PROCESSES="1", CADRET_LOG_LEVEL="warning", PYTHONPATH=str(args.repo))
    if args.cache is not None:
        env["CADRET_CACHE_DIR"] = str(args.cache)
    if args.cads is not None:
        env["CADRET_CAD_ROOT"] = str(args.cads)
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "cadret", "serve", "--port", str(port)], cwd=args.repo, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        wait_ready(proc, port, "server")
        rng = np.random.default_rng(0)
        if args.kind == "points":
            pts = (rng.random((900_000, 3)) - 0.5).round(6).tolist()  # ~24 MB of JSON
            obj = {"points": pts, "box": {"center": [0, 0, 0], "extents": [1, 1, 1]}}
        else:
            obj = {"voxels": {"indices": rng.integers(0, 32, size=(1_000_000, 3)).tolist()}, "scale": [1, 1, 1]}
        body = json.dumps({"objects": [obj], "top_k": 1}).encode()
        idle = live_latencies(base, 5.0)
        stop, big = threading.Event(), []

        def sender():
            with httpx.Client(base_url=base, timeout=120) as c:
                while not stop.is_set():
                    t = time.perf_counter()
                    r = c.post("/retrieve", content=body, headers={"content-type": "application/json"})
                    big.append((time.perf_counter() - t, r.status_code))

        thread = threading.Thread(target=sender)
        thread.start()
        time.sleep(1.0)
        loaded = live_latencies(base, args.seconds)
        stop.set()
        thread.join()
        ms = lambda xs, q: float(np.percentile(np.asarray(xs) * 1e3, q))  # noqa: E731
        print(f"server from {args.repo}; {args.kind} body {len(body) / 1e6:.1f} MB; /health/live idle p50 {ms(idle, 50):.1f} ms, p99 {ms(idle, 99):.1f} ms; "
              f"during the large posts p50 {ms(loaded, 50):.1f} ms, p99 {ms(loaded, 99):.1f} ms "
              f"({len(loaded)} probes); large requests {len(big)}, p50 {ms([t for t, _ in big], 50):.0f} ms, "
              f"statuses {sorted({s for _, s in big})}")
    finally:
        stop_server(proc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
