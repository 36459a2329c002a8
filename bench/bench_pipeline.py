"""The retrieval pipeline's cost: /retrieve p50/p99 with the defaults (4 headings, re-rank 100)
against ``heading_search: 1, rerank: 0`` and ``box_search: 4``, and the re-ranking step alone.

    nice .venv/bin/python bench/bench_pipeline.py [--cads DIR] [--cache DIR] [--requests 200]

Runs a real `cadret serve` (one process, so the two settings share one encoder thread) on the
given database and cache (default: the embedded default of `make serve`, generated when
missing), and times requests over HTTP, the two settings alternating request by request so
both see the same host speed. Then times ``index.rerank.rank_candidates`` in this process on
the served index (4 headings, N = RERANK): what re-ranking itself adds to a request.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.serving import free_port, stop_server, wait_ready  # noqa: E402

DEFAULTS = {}
LEARNED_ONLY = {"heading_search": 1, "rerank": 0}
BOX_SEARCH_4 = {"box_search": 4}
RERANK_400 = {"rerank": 400}  # a larger pool (docs/EXPERIMENTS.md)


def bodies(db: Path) -> dict[str, dict]:
    from geometry import GridSpec, OrientedBox
    from readers.shapenet import read_catalog
    from readers.voxel_cache import voxelize_cad

    entries = read_catalog(db)
    vox = voxelize_cad(entries[0].mesh_path, GridSpec())
    packed = base64.b64encode(np.packbits(vox.occupancy.reshape(-1)).tobytes()).decode()
    rng = np.random.default_rng(0)
    box = OrientedBox.from_yaw([1.0, 0.5, 2.0], vox.extents * 1.5, 0.4, up="z")
    pts = box.box_to_world((rng.random((100_000, 3)) - 0.5) * box.extents * 0.9).astype("<f4")
    box_json = {"center": box.center.tolist(), "extents": box.extents.tolist(), "rotation": {"yaw": 0.4, "up": "z"}}
    return {
        "1 voxel object": {"objects": [{"voxels": {"packed": packed}, "scale": vox.scale.tolist()}], "top_k": 5},
        "100k points + box (base64)": {"objects": [{"points": {"base64": base64.b64encode(pts.tobytes()).decode()},
                                                   "box": box_json}], "top_k": 5},
    }


def _rerank_inputs(cache: Path, n: int, repeats: int, seed: int):
    """Yields (index, query rows, their grids, embeddings, candidates): ``repeats`` objects of 4
    headings, each a stored CAD's own grid, and their ``n`` learned candidates."""
    from index.store import IndexStore

    index = IndexStore(cache / "index").load().index
    rng = np.random.default_rng(seed)
    for _ in range(repeats):
        q = rng.choice(index.size, size=4, replace=False)
        grids = np.unpackbits(index.grids[q], axis=1).reshape(4, 32, 32, 32).astype(bool)
        emb = index.embeddings[q]
        _, cand = index.search(emb, n)
        yield index, q, grids, emb, cand


def rerank_step(cache: Path, n: int, repeats: int = 200, box_search: int = 1,
                size: float | None = 1.0) -> tuple[float, float]:
    """Returns (p50 ms, p99 ms) of rank_candidates over 4 headings and ``n`` candidates, for a
    box ``size`` m across (1: the real-size term on, as for a points query; None: off)."""
    from index.rerank import BOX_SEARCH, Ranking, rank_candidates

    times = []
    for index, q, grids, emb, cand in _rerank_inputs(cache, n, repeats, seed=1):
        t = time.perf_counter()
        rank_candidates(index, grids, index.scales[q].astype(np.float32), emb, cand,
                        Ranking(5, n, box_scales=BOX_SEARCH[box_search]), size)
        times.append(time.perf_counter() - t)
    a = np.asarray(times[10:]) * 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def size_cost(cache: Path, n: int, repeats: int = 400) -> tuple[float, float, float]:
    """Returns the p50 ms of FAISS search + rank_candidates with the real size off, with the
    size term in the re-rank score only, and with it also choosing the candidates (the size
    prior, ``SIZE_POOL`` times the rows searched): the three run in turn on the same objects (the
    host's drift cancels in the ratios)."""
    from index.rerank import Ranking, candidate_pool, rank_candidates

    arms = {"off": (Ranking(5, n, size_tau=None), None), "score": (Ranking(5, n, size_prior=0.0), 1.0),
            "prior": (Ranking(5, n), 1.0)}
    times: dict[str, list[float]] = {a: [] for a in arms}
    for i, (index, q, grids, emb, _) in enumerate(_rerank_inputs(cache, n, repeats, seed=2)):
        order = list(arms)[i % 3:] + list(arms)[:i % 3]
        for arm in order:
            ranking, size = arms[arm]
            t = time.perf_counter()
            _, cand = index.search(emb, candidate_pool(ranking, size is not None))
            rank_candidates(index, grids, index.scales[q].astype(np.float32), emb, cand, ranking, size)
            times[arm].append(time.perf_counter() - t)
    return tuple(float(np.median(np.asarray(times[a][10:])) * 1e3) for a in arms)  # type: ignore[return-value]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", type=Path, default=Path(os.environ.get("CADRET_CACHE_DIR", Path.home() / ".cache/cadret")))
    ap.add_argument("--cads", type=Path, default=None, help="default: the embedded default database")
    ap.add_argument("--requests", type=int, default=200)
    args = ap.parse_args()

    env = dict(os.environ, CADRET_CACHE_DIR=str(args.cache), CADRET_PROCESSES="1", CADRET_LOG_LEVEL="warning",
               CADRET_TORCH_THREADS="1")
    if args.cads is not None:
        env["CADRET_CAD_ROOT"] = str(args.cads)
    port = free_port()
    log = Path("/tmp/cadret-bench-pipeline.log")
    proc = subprocess.Popen([sys.executable, "-m", "cadret", "serve", "--port", str(port)], cwd=REPO, env=env,
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)
    try:
        wait_ready(proc, port, f"server (see {log})")
        base = f"http://127.0.0.1:{port}"
        with httpx.Client(base_url=base, timeout=120) as http:
            # /index names the catalog root to admins only: the default database's folder otherwise
            db = args.cads or args.cache / "default-db-3049-seed0"
            for name, body in bodies(db).items():
                payloads = {label: json.dumps({**body, **opts}).encode()
                            for label, opts in (("defaults", DEFAULTS), ("heading 1, rerank 0", LEARNED_ONLY),
                                                ("box_search 4", BOX_SEARCH_4), ("rerank 400", RERANK_400))}
                times = {label: [] for label in payloads}
                n = args.requests if "voxel" in name else max(20, args.requests // 4)
                for i in range(n + 5):
                    for label, payload in payloads.items():
                        t = time.perf_counter()
                        r = http.post("/retrieve", content=payload, headers={"content-type": "application/json"})
                        dt = time.perf_counter() - t
                        if r.status_code != 200:
                            raise RuntimeError(r.text)
                        if i >= 5:  # warm-up
                            times[label].append(dt)
                for label, ts in times.items():
                    a = np.asarray(ts) * 1e3
                    print(f"/retrieve {name}, {label}: p50 {np.percentile(a, 50):.1f} ms, "
                          f"p99 {np.percentile(a, 99):.1f} ms ({n} requests)", flush=True)
    finally:
        stop_server(proc)
    from index.faiss_index import set_faiss_threads
    from index.rerank import RERANK

    set_faiss_threads(1)  # as a served process searches (Settings.faiss_threads), not all cores
    for n, boxes in [(n, 1) for n in sorted({100, RERANK, 400})] + [(RERANK, 4)]:
        p50, p99 = rerank_step(args.cache, n, box_search=boxes)
        print(f"re-ranking step alone (4 headings, N = {n}, box_search {boxes}, real size on): "
              f"p50 {p50:.2f} ms, p99 {p99:.2f} ms")
    off, score, prior = size_cost(args.cache, RERANK)
    print(f"search + re-ranking, real size off / in the score / also choosing the candidates, in turn per call "
          f"(N = {RERANK}): p50 {off:.2f} / {score:.2f} / {prior:.2f} ms ({score / off:.3f}x, {prior / off:.3f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
