"""The HTTP request path of POST /retrieve on its own: the encoder call cached, one process.

Usage::

    .venv/bin/python bench/bench_request_path.py [--work /tmp/bsvc] [--rounds 3] [--seconds 8]

Starts the service app under uvicorn (one process, inline encoder) with the batcher's
``embed`` answering every request with the result of its first real call, so what is left
is HTTP, parsing, validation, reading the grid, the matches and the answer. Runs wrk
(bench/wrk_retrieve.sh, 16 connections, one voxel object per request) against it in rounds,
alternating two entries:
- ``direct``: the service as it runs (``RetrieveEntry`` answers POST /retrieve before
  FastAPI's stack);
- ``fastapi``: the same app with ``RetrieveEntry`` passing every request on, so FastAPI's
  route (the same ``answer`` function) serves it.
Prints req/s per round and the medians. The server process is CPU-bound on one core, so
1 / (req/s) is its CPU per request. Needs `wrk` and the bench database of
bench/bench_service.py (``--work``: ``db-3049`` and its warm ``cache``).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.serving import free_port, stop_server, wait_ready, wrk_requests_per_s  # noqa: E402


def serve(work: Path, port: int, entry: str) -> None:
    """Runs the app with the encoder call cached (in this process, until killed)."""
    import uvicorn

    from service.app import create_app
    from service.batcher import MicroBatcher
    from service.routes import retrieve
    from service.settings import Settings

    real = MicroBatcher.embed
    cached = {}

    async def embed_once(self, encoder, occupancy, scale, search=None):
        if "result" not in cached:
            cached["result"] = await real(self, encoder, occupancy, scale, search)
        return cached["result"]

    MicroBatcher.embed = embed_once
    if entry == "fastapi":
        async def pass_on(self, scope, receive, send):
            await self.app(scope, receive, send)

        retrieve.RetrieveEntry.__call__ = pass_on
    settings = Settings(cad_root=work / "db-3049", cache_dir=work / "cache", torch_threads=1,
                        faiss_threads=1, encoder_workers=0, log_level="warning")
    uvicorn.run(create_app(settings, freeze_gc=True), host="127.0.0.1", port=port,
                log_level="warning", access_log=False)


def measure(work: Path, entry: str, seconds: float) -> float:
    """Returns wrk's requests/s against a fresh server of ``entry``."""
    port = free_port()
    proc = subprocess.Popen([sys.executable, __file__, "--serve", entry, "--port", str(port), "--work", str(work)],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    try:
        wait_ready(proc, port, f"server ({entry})", timeout=300)
        return wrk_requests_per_s(f"http://127.0.0.1:{port}", seconds, 1)
    finally:
        stop_server(proc)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", type=Path, default=Path("/tmp/bsvc"))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--serve", choices=("direct", "fastapi"), help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        serve(args.work, args.port, args.serve)
        return 0
    if not (args.work / "db-3049" / "catalog.json").is_file():
        print(f"no bench database in {args.work}: run bench/bench_service.py --work {args.work} first")
        return 1
    results: dict[str, list[float]] = {"fastapi": [], "direct": []}
    for r in range(1, args.rounds + 1):
        for entry in results:
            rps = measure(args.work, entry, args.seconds)
            results[entry].append(rps)
            print(f"round {r}: {entry:7s} {rps:8.1f} req/s = {1e6 / rps:.0f} us of CPU per request "
                  f"(encoder call cached, one process, wrk 16 connections, 1 object)", flush=True)
    med = {k: float(np.median(v)) for k, v in results.items()}
    for entry, value in med.items():
        print(f"median {entry}: {value:.1f} req/s")
    print(f"direct / fastapi: {med['direct'] / med['fastapi']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
