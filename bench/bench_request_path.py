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
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measure(work: Path, entry: str, seconds: float) -> float:
    port = _free_port()
    proc = subprocess.Popen([sys.executable, __file__, "--serve", entry, "--port", str(port), "--work", str(work)],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 300
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"server ({entry}) exited with {proc.returncode}")
            try:
                if httpx.get(base + "/health/ready", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"server ({entry}) not ready after 300 s")
            time.sleep(0.1)
        out = subprocess.run(["bash", str(REPO / "bench" / "wrk_retrieve.sh"), base, "16", str(int(seconds)), "1"],
                             capture_output=True, text=True, check=True).stdout
        return float(next(ln for ln in out.splitlines() if ln.startswith("Requests/sec:")).split()[1])
    finally:
        proc.terminate()
        proc.wait(30)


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
