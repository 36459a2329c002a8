"""ShapeNet size end to end: `cadret index build` and `cadret serve` on a 51,300-model database.

    cadret synth cads --out DB --count 51300 --seed 0                    # once, ~4 min quiet
    nice .venv/bin/python bench/bench_scale.py build --cads DB --work DIR [--types flat hnsw]
    nice .venv/bin/python bench/bench_scale.py serve --cads DB --work DIR [--starts 3]
    nice .venv/bin/python bench/bench_pipeline.py --cads DB --cache DIR/cache   # /retrieve p50/p99
    nice .venv/bin/python bench/bench_scale.py rerank --work DIR [--rows 1000000]   # re-ranking, cold/warm page cache

``build`` runs `cadret index build` as a child process, once per index type, into
``DIR/cache`` (voxel and embedding caches) and ``DIR/store-<type>``: the first is the cold
build (empty caches: every mesh voxelised on all cores, every CAD embedded), the next ones read
the caches and only build FAISS. For each: wall and CPU seconds (the build and its voxelising
workers), peak RSS of the largest process, and the index version's size on disk.

``serve`` times `cadret serve` (one process) from start to the first 200 of
``/health/ready``: cold (no index store in ``DIR/cache``: built from the warm caches) then
``--starts`` warm starts (the store loaded), each also until ``/health/ready`` reports the
catalog compared (``catalog_checked_s``: with ``--catalog-check background``, the default, the
folder is read after ready; ``startup`` reads it before). Then it starts `cadret serve --processes 1` and
``--processes 2`` and reads every server process's ``/proc/<pid>/smaps_rollup``: the target is
the memory of the two processes together at most 1.5x the RSS of one (the index's embeddings,
grids and FAISS vectors are memory-mapped from the store and shared), counted as their PSS
and as their private pages plus their shared pages once.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.serving import free_port, stop_server, wait_ready  # noqa: E402

CHECKPOINT = REPO / "checkpoints" / "default"


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def build(args) -> list[dict]:
    rows = []
    cache = args.work / "cache"
    for index_type in args.types:
        store = args.work / f"store-{index_type}"
        shutil.rmtree(store, ignore_errors=True)
        cmd = [sys.executable, "-m", "cadret", "index", "build", "--cads", str(args.cads),
               "--checkpoint", str(CHECKPOINT), "--out", str(store), "--cache-dir", str(cache),
               "--index-type", index_type]
        if args.workers:
            cmd += ["--workers", str(args.workers)]
        cold = not (cache / "voxels").is_dir()
        cpu0, t0 = _children_cpu(), time.perf_counter()
        out = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=True)
        wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
        version = store / "versions" / (store / "CURRENT").read_text().strip()
        row = {"stage": "build", "index_type": index_type, "caches": "cold" if cold else "warm",
               "wall_s": round(wall, 1), "cpu_s": round(cpu, 1),
               "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024),
               "index_mb": round(_du(version) / 2**20, 1), "load": os.getloadavg()[0],
               "output": out.stdout.strip().splitlines()[-1]}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def _serve(args, processes: int, port: int, log):
    env = dict(os.environ, CADRET_CAD_ROOT=str(args.cads), CADRET_CHECKPOINT=str(CHECKPOINT),
               CADRET_CACHE_DIR=str(args.work / "cache"), CADRET_PROCESSES=str(processes),
               CADRET_CATALOG_CHECK=args.catalog_check)
    env.pop("CADRET_INDEX_DIR", None)
    return subprocess.Popen([sys.executable, "-m", "cadret", "serve", "--port", str(port)], cwd=REPO, env=env,
                            stdout=log, stderr=subprocess.STDOUT)


def _rollup(pid: int) -> dict[str, int]:
    """Returns the kB fields of /proc/<pid>/smaps_rollup (Rss, Pss, ...)."""
    out = {}
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]:
        key, value = line.split(":", 1)
        out[key.strip()] = int(value.split()[0])
    return out


def _private(rollup: dict[str, int]) -> int:
    return rollup.get("Private_Clean", 0) + rollup.get("Private_Dirty", 0)


def _checking(http, port: int) -> bool:
    """Returns whether /health/ready says the catalog is still being compared."""
    return http.get(f"http://127.0.0.1:{port}/health/ready").json().get("catalog") == "checking"


def _latency_during_check(port: int, body: dict, after: int = 100) -> dict:
    """Returns /retrieve p50/p99 (ms) of one voxel object sent back to back while
    /health/ready says the catalog is being checked, and for ``after`` requests once it is not."""
    import httpx
    import numpy as np

    during, later = [], []
    with httpx.Client(timeout=30) as http:
        checking = _checking(http, port)
        while checking or len(later) < after:
            t = time.perf_counter()
            http.post(f"http://127.0.0.1:{port}/retrieve", json=body).raise_for_status()
            (during if checking else later).append((time.perf_counter() - t) * 1000)
            checking = checking and _checking(http, port)

    def q(v, p):
        return round(float(np.percentile(v, p)), 1) if v else None

    return {"during_n": len(during), "during_p50_ms": q(during, 50), "during_p99_ms": q(during, 99),
            "after_p50_ms": q(later, 50), "after_p99_ms": q(later, 99)}


def _catalog_checked(port: int, timeout: float = 600) -> float:
    """Returns the perf_counter time once /health/ready says the catalog was compared."""
    import httpx

    deadline = time.monotonic() + timeout
    with httpx.Client(timeout=5) as http:
        while time.monotonic() < deadline:
            if not _checking(http, port):
                return time.perf_counter()
            time.sleep(0.05)
    raise RuntimeError(f"the catalog check did not finish in {timeout:.0f} s")


def serve(args) -> list[dict]:
    import httpx

    rows = []
    log = open(args.work / "serve.log", "w")
    starts = []
    if not args.warm_only:
        shutil.rmtree(args.work / "cache" / "index", ignore_errors=True)  # the first start is cold
    body = None
    if args.requests_during_check:
        from bench.bench_pipeline import bodies

        body = bodies(args.cads)["1 voxel object"]
    for i in range(args.starts + (0 if args.warm_only else 1)):
        port = free_port()
        t0 = time.perf_counter()
        proc = _serve(args, 1, port, log)
        try:
            wait_ready(proc, port, "cadret serve", timeout=3600)
            starts.append(time.perf_counter() - t0)
            latency = _latency_during_check(port, body) if args.requests_during_check else {}
            checked = _catalog_checked(port) - t0  # the background check's answer after ready
        finally:
            stop_server(proc)
        row = {"stage": "start", "kind": "cold" if i == 0 and not args.warm_only else "warm", "seconds": round(starts[-1], 2),
               "catalog_checked_s": round(checked, 2), **latency, "load": os.getloadavg()[0]}
        rows.append(row)
        print(json.dumps(row), flush=True)
    warm = starts if args.warm_only else starts[1:]
    rows.append({"stage": "warm start median", "seconds": round(statistics.median(warm), 2)})
    print(json.dumps(rows[-1]), flush=True)

    memory = {}
    for processes in (1, 2):
        port = free_port()
        proc = _serve(args, processes, port, log)
        try:
            wait_ready(proc, port, "cadret serve", timeout=600)
            # the server processes are those that answer (not the supervisor, nor
            # multiprocessing's resource tracker); a new connection each time: the kernel picks
            pids: set[int] = set()
            with httpx.Client(timeout=5, limits=httpx.Limits(max_keepalive_connections=0)) as http:
                deadline = time.time() + 300
                # steady state: every process ready and past its catalog check
                while len(pids) < processes and time.time() < deadline:
                    r = http.get(f"http://127.0.0.1:{port}/health/ready")
                    if r.status_code == 200 and r.json().get("catalog") != "checking":
                        pids.add(int(r.json()["pid"]))
                    else:
                        time.sleep(0.2)
            roll = [_rollup(p) for p in sorted(pids)]
            memory[processes] = roll
            row = {"stage": "memory", "processes": processes, "rss_mb": [round(r["Rss"] / 1024) for r in roll],
                   "pss_mb": [round(r["Pss"] / 1024) for r in roll],
                   "private_mb": [round(_private(r) / 1024) for r in roll],
                   "shared_mb": [round((r["Rss"] - _private(r)) / 1024) for r in roll]}
            rows.append(row)
            print(json.dumps(row), flush=True)
        finally:
            stop_server(proc)
    one = memory[1][0]["Rss"]
    # PSS also splits pages with unrelated processes that map the same libraries; the second
    # figure counts the two servers' private pages each and their shared pages once
    two_pss = sum(r["Pss"] for r in memory[2])
    two_own = sum(_private(r) for r in memory[2]) + max(r["Rss"] - _private(r) for r in memory[2])
    rows.append({"stage": "memory ratio", "two_pss_over_one_rss": round(two_pss / one, 2),
                 "two_private_plus_shared_once_over_one_rss": round(two_own / one, 2)})
    print(json.dumps(rows[-1]), flush=True)
    log.close()
    return rows


def _tiled_index(stored, rows: int, folder: Path, seed: int = 0):
    """Returns a stand-in of the store's index with `rows` CADs: its grids tiled into a
    memory-mapped ``folder/grids.npy`` (written once), embeddings, scales and grid counts tiled
    in memory, and a map from each stored row to its copies (a catalog of near-duplicates whose
    neighbours lie anywhere in the file, as in catalog order)."""
    from types import SimpleNamespace

    import numpy as np

    index = stored.index
    n = index.size
    copies = -(-rows // n)
    order = np.random.default_rng(seed).permutation(n * copies)[:rows]  # tiled row -> its slot
    source = order % n  # the stored row each tiled row copies
    path = folder / "grids.npy"
    shape = (rows, index.grids.shape[1])
    if not path.is_file() or np.load(path, mmap_mode="r").shape != shape:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / "grids.npy.partial"
        out = np.lib.format.open_memmap(tmp, mode="w+", dtype=index.grids.dtype, shape=shape)
        for lo in range(0, rows, 65536):
            out[lo:lo + 65536] = index.grids[source[lo:lo + 65536]]
        out.flush()
        del out
        os.replace(tmp, path)
    tiled = SimpleNamespace(
        size=rows, grids=np.load(path, mmap_mode="r"), embeddings=np.asarray(index.embeddings)[source],
        scales=np.asarray(index.scales)[source], grid_counts=np.asarray(index.grid_counts)[source])
    by_source = np.argsort(source, kind="stable")
    starts = np.searchsorted(source[by_source], np.arange(n + 1))
    return tiled, path, (by_source, starts)


def rerank(args) -> list[dict]:
    """Re-ranking (4 headings, N = RERANK) with the CAD grids' pages warm, then evicted before
    every query: the grids are read from the memory-mapped ``grids.npy`` (madvise DONTNEED drops
    this process's mapping of them, posix_fadvise DONTNEED the page cache's copy). With
    ``--rows`` above the store's size, the store is tiled to that many CADs (``_tiled_index``)
    and each learned candidate is one of its copies drawn at random; warm then means the whole
    file read into the page cache first, as a long-running server's would be. Each state is
    timed without and with the candidates' pages advised first (``index.rerank.PREFETCH``)."""
    import mmap

    import numpy as np

    from index.rerank import RERANK, Ranking, rank_candidates
    from index.store import IndexStore, _mapping

    stored = IndexStore(args.work / "cache" / "index").load()
    index = stored.index
    rng = np.random.default_rng(1)
    if args.rows and args.rows > index.size:
        target, grids_file, (by_source, starts) = _tiled_index(stored, args.rows, args.work / f"rerank-{args.rows}")

        def copy_of(rows: np.ndarray) -> np.ndarray:
            lo, hi = starts[rows], starts[rows + 1]
            return by_source[lo + (rng.random(rows.shape) * (hi - lo)).astype(np.int64)]
    else:
        target, grids_file = index, stored.path / "grids.npy"

        def copy_of(rows: np.ndarray) -> np.ndarray:
            return rows
    mapping, _ = _mapping(target.grids)

    def evict() -> None:
        mapping.madvise(mmap.MADV_DONTNEED)
        fd = os.open(grids_file, os.O_RDONLY)
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)

    def read_all() -> None:
        with open(grids_file, "rb") as handle:
            while handle.read(1 << 24):
                pass

    import index.rerank as rerank_module

    rows = []
    for kind, prefetch in (("warm", False), ("warm", True), ("cold", False), ("cold", True)):
        rerank_module.PREFETCH = prefetch
        if kind == "warm":
            read_all()
        times = []
        for _ in range(args.queries):
            q = rng.choice(index.size, size=4, replace=False)
            occ = np.unpackbits(np.asarray(index.grids[q]), axis=1).reshape(4, 32, 32, 32).astype(bool)
            emb = np.asarray(index.embeddings[q])
            _, cand = index.search(emb, RERANK)
            cand = np.where(cand >= 0, copy_of(np.maximum(cand, 0)), -1)
            if kind == "cold":
                evict()
            t = time.perf_counter()
            rank_candidates(target, occ, index.scales[q].astype(np.float32), emb, cand, Ranking(5, RERANK))
            times.append((time.perf_counter() - t) * 1e3)
        row = {"stage": "rerank", "page_cache": kind, "prefetch": prefetch, "rows": int(target.size), "candidates": RERANK,
               "p50_ms": round(statistics.median(times), 2), "p99_ms": round(float(np.percentile(times, 99)), 2),
               "queries": args.queries}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("build", "serve", "rerank"))
    ap.add_argument("--cads", type=Path, default=None, help="CAD database (build, serve)")
    ap.add_argument("--work", type=Path, required=True, help="caches, stores and logs")
    ap.add_argument("--types", nargs="+", default=["flat", "hnsw"], help="index types to build, in order")
    ap.add_argument("--workers", type=int, default=None, help="voxelising processes (default: every core)")
    ap.add_argument("--starts", type=int, default=3, help="warm starts")
    ap.add_argument("--warm-only", action="store_true", help="serve: keep the store, no cold start")
    ap.add_argument("--catalog-check", choices=("background", "startup"), default="background",
                    help="serve: CADRET_CATALOG_CHECK of the timed starts")
    ap.add_argument("--requests-during-check", action="store_true",
                    help="serve: time /retrieve (one voxel object) while the catalog is checked, then after")
    ap.add_argument("--queries", type=int, default=100, help="re-ranked objects per page-cache state")
    ap.add_argument("--rows", type=int, default=0,
                    help="rerank: tile the store to this many CADs (e.g. 1000000; a 4 GB grids file)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if args.what != "rerank" and args.cads is None:
        ap.error(f"{args.what} needs --cads")
    args.work.mkdir(parents=True, exist_ok=True)
    rows = {"build": build, "serve": serve, "rerank": rerank}[args.what](args)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
