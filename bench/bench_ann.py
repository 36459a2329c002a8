"""FAISS at up to a million CAD embeddings: flat, HNSW, IVF-Flat, IVF-PQ.

Usage: nice .venv/bin/python bench/bench_ann.py [--n 1000000] [--store DIR | --base-count 2000]
       [--queries 200] [--threads 1] [--json OUT] [--flat-sweep]

The vectors are drawn from the embedding distribution of a real database, not uniform noise:
the base set is the embeddings of an index store (``--store``: a ``cadret index build --out``
folder, e.g. the 3,049 default database's ``~/.cache/cadret/index``), or, without one, a synthetic
database of ``--base-count`` CADs generated, voxelised and embedded with the shipped checkpoint.
Each of the N vectors is one base CAD moved part of the way towards one of its 10 nearest
neighbours (a shape between two catalog shapes, as a bigger catalog fills the space between
them) plus Gaussian noise with the covariance of those neighbour differences, renormalised.
Queries are drawn the same way from another seed with twice the noise (a scan embeds less
cleanly than a CAD).

For each configuration it prints recall@100 against exact search, the median (p50) latency of
one query and of a batch of 64 (``--threads`` FAISS threads, 1 = what each service process
pins), build time and index memory (the serialised index, which is what it holds in RAM).
``--flat-sweep`` also times exact search at growing N: where it crosses the 2 ms budget is the
``CADRET_INDEX_TYPE=auto`` threshold (index/faiss_index.py).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import faiss  # noqa: E402
import numpy as np  # noqa: E402

from index.faiss_index import HNSW_EF_CONSTRUCTION  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
K = 100


def base_embeddings(store: Path | None, base_count: int) -> tuple[np.ndarray, str]:
    """Returns (B, E) unit CAD embeddings and where they came from."""
    if store is not None:
        from index.store import IndexStore

        stored = IndexStore(store).load()
        return np.asarray(stored.index.embeddings, dtype=np.float32), f"store {store} ({stored.manifest.count} CADs)"
    from index.build import load_or_build
    from model.checkpoint import load_checkpoint
    from synth.cads import generate_database

    work = Path(tempfile.mkdtemp(prefix="bench-ann-"))
    generate_database(work / "cads", count=base_count, seed=0, workers=2)
    loaded = load_checkpoint(REPO / "checkpoints" / "default")
    loaded.encoder.eval()
    stored, _ = load_or_build(work / "cads", loaded, work / "cache")
    return np.asarray(stored.index.embeddings, dtype=np.float32), (
        f"synthetic database of {base_count} CADs (seed 0) embedded with checkpoints/default")


def draw(base: np.ndarray, n: int, seed: int, noise: float) -> np.ndarray:
    """Returns (n, E) unit vectors from the neighbourhood structure of ``base`` (module doc)."""
    rng = np.random.default_rng(seed)
    b = base.shape[0]
    flat = faiss.IndexFlatIP(base.shape[1])
    flat.add(base)
    _, nn = flat.search(base, 11)  # (B, 11), column 0 is the CAD itself
    nn = nn[:, 1:]
    diffs = (base[nn] - base[:, None, :]).reshape(-1, base.shape[1])  # (B*10, E)
    chol = np.linalg.cholesky(np.cov(diffs.T) + 1e-8 * np.eye(base.shape[1]))
    out = np.empty((n, base.shape[1]), dtype=np.float32)
    step = 100_000
    for start in range(0, n, step):
        m = min(step, n - start)
        i = rng.integers(0, b, m)
        j = nn[i, rng.integers(0, nn.shape[1], m)]
        t = rng.uniform(0.0, 0.5, (m, 1))
        v = base[i] + t * (base[j] - base[i]) + noise * rng.standard_normal((m, base.shape[1])) @ chol.T
        out[start:start + m] = v / np.linalg.norm(v, axis=1, keepdims=True)
    return out


def p50_ms(fn, reps: int) -> float:
    times = []
    for r in range(reps):
        t0 = time.perf_counter()
        fn(r)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def measure(name: str, index, queries: np.ndarray, truth: np.ndarray, build_s: float,
            set_param=None, values=(None,)) -> list[dict]:
    rows = []
    mem = faiss.serialize_index(index).nbytes
    batches = max(1, len(queries) // 64)
    for value in values:
        if set_param is not None:
            set_param(index, value)
        _, found = index.search(queries, K)
        recall = float(np.mean([len(np.intersect1d(f, t)) / K for f, t in zip(found, truth, strict=True)]))
        n_single = min(len(queries), 200)
        single = p50_ms(lambda r: index.search(queries[r:r + 1], K), n_single)
        batch = p50_ms(lambda r: index.search(queries[(r % batches) * 64:(r % batches) * 64 + 64], K),
                       max(5, batches))
        row = {"index": name, "param": value, "recall@100": round(recall, 4), "p50_ms": round(single, 3),
               "p50_batch64_ms": round(batch, 2), "build_s": round(build_s, 1),
               "memory_mb": round(mem / 2**20, 1)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="database vectors")
    parser.add_argument("--store", type=Path, default=None, help="index store whose embeddings are the base")
    parser.add_argument("--base-count", type=int, default=2000, help="synthetic base CADs without --store")
    parser.add_argument("--queries", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1, help="FAISS threads while searching")
    parser.add_argument("--build-threads", type=int, default=2, help="FAISS threads while building")
    parser.add_argument("--only", nargs="+", default=["flat", "hnsw32", "hnsw16", "ivf", "ivfpq"])
    parser.add_argument("--nlist", type=int, default=None, help="IVF lists (default 4 sqrt(N))")
    parser.add_argument("--flat-sweep", action="store_true", help="exact search p50 at growing N")
    parser.add_argument("--json", type=Path, default=None, help="also write every row here")
    args = parser.parse_args()

    t0 = time.perf_counter()
    base, source = base_embeddings(args.store, args.base_count)
    xb = draw(base, args.n, seed=1, noise=0.3)
    xq = draw(base, args.queries, seed=2, noise=0.6)
    dim = xb.shape[1]
    print(f"base: {source}; {args.n} x {dim} vectors drawn in {time.perf_counter() - t0:.1f} s", flush=True)

    faiss.omp_set_num_threads(args.build_threads)
    exact = faiss.IndexFlatIP(dim)
    exact.add(xb)
    _, truth = exact.search(xq, K)
    rows: list[dict] = []

    def built(make):
        faiss.omp_set_num_threads(args.build_threads)
        t = time.perf_counter()
        index = make()
        seconds = time.perf_counter() - t
        faiss.omp_set_num_threads(args.threads)
        return index, seconds

    nlist = args.nlist or int(4 * np.sqrt(args.n))

    def make_hnsw(m: int):
        index = faiss.IndexHNSWFlat(dim, m, faiss.METRIC_INNER_PRODUCT)
        index.hnsw.efConstruction = HNSW_EF_CONSTRUCTION
        index.add(xb)
        return index

    def make_ivf(kind: str):
        quantizer = faiss.IndexFlatIP(dim)
        if kind == "ivf":
            index = faiss.IndexIVFFlat(quantizer, dim, nlist, faiss.METRIC_INNER_PRODUCT)
        else:
            index = faiss.IndexIVFPQ(quantizer, dim, nlist, 32, 8, faiss.METRIC_INNER_PRODUCT)
        index.cp.seed = 0
        train = xb[np.random.default_rng(0).choice(len(xb), min(len(xb), 64 * nlist), replace=False)]
        index.train(train)
        index.add(xb)
        index.own_fields = True
        quantizer.this.disown()
        return index

    for name in args.only:  # in the order given
        if name == "flat":
            index, s = built(lambda: exact)
            rows += measure("flat", index, xq, truth, s)
        elif name in ("hnsw16", "hnsw32"):
            m = int(name[4:])
            index, s = built(lambda m=m: make_hnsw(m))
            rows += measure(f"hnsw M{m}", index, xq, truth, s,
                            lambda ix, v: setattr(ix.hnsw, "efSearch", v), (100, 128, 192, 256, 384, 512))
            del index
        elif name in ("ivf", "ivfpq"):
            index, s = built(lambda name=name: make_ivf(name))
            rows += measure(f"{name} nlist {nlist}", index, xq, truth, s,
                            lambda ix, v: setattr(ix, "nprobe", v), (8, 16, 32, 64, 128))
            del index

    if args.flat_sweep:
        faiss.omp_set_num_threads(args.threads)
        for n in (10_000, 25_000, 50_000, 100_000, 200_000, 400_000, 1_000_000):
            if n > args.n:
                break
            sub = faiss.IndexFlatIP(dim)
            sub.add(xb[:n])
            ms = p50_ms(lambda r, sub=sub: sub.search(xq[r % len(xq):r % len(xq) + 1], K), 100)
            row = {"index": "flat sweep", "n": n, "p50_ms": round(ms, 3)}
            rows.append(row)
            print(json.dumps(row), flush=True)

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {peak:.0f} MiB; total {time.perf_counter() - t0:.0f} s", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"n": args.n, "source": source, "threads": args.threads,
                                         "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
