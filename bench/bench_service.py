"""Service benchmark: cold/warm start on 3,049 CADs, /retrieve latency, throughput under load.

Usage::

    nice .venv/bin/python bench/bench_service.py [--work DIR] [--count 3049] [--requests 200]
        [--latency-only]

Prints:
- database generation time (synth.cads, once);
- cold start: `cadret serve` process start -> /health/ready with empty caches
  (voxelise + embed + index + persist), and warm start with the caches and index on disk;
- /retrieve latency p50/p99 over real HTTP for one voxel object (bit-packed) and for one
  points + box object with 100k points: float32 base64 in JSON and a multipart body with the
  points as an NPY file part (the two alternating request by request, so both see the same
  host speed), then as a JSON list;
- throughput with 16 concurrent clients as a share of the raw batched encoder throughput
  measured in the same run: embed_numpy at batch 64 in six set-ups (the eager encoder, the
  service's frozen + optimised graph, or the frozen graph without optimize_for_inference;
  one caller with 2 torch threads, or 2 callers with 1 thread each); the share is taken of
  the best of the six, so no set-up flatters the service. The raw encoder runs
  in this process while the server idles. Then --rounds rounds (3) of every load, each load
  between two 6 s measurements of the best set-up and its share taken of their mean (the
  host's speed drifts within minutes on this shared machine); the median over the rounds is
  printed. Loads: once per value of --objects-per-request: 1 (one object per call, the worst
  case) and 8 (a scanned room's objects in one call, as a reconstruction app sends them;
  Scan2CAD rooms hold ~6-10).
  The 16 clients are Python threads on the same machine (httpx, the body encoded once), so
  their own HTTP cost is counted against the service. When `wrk` (a C load generator) is
  on PATH, the same loads run again through bench/wrk_retrieve.sh (16 connections), whose
  client costs ~3% of a core: the service's figure with the client's CPU mostly taken out.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.serving import free_port, stop_server, wait_ready, wrk_requests_per_s  # noqa: E402


def start_server(env: dict, port: int, log: Path) -> tuple[subprocess.Popen, float]:
    """Starts `cadret serve`; returns (process, seconds until /health/ready answered 200)."""
    t0 = time.perf_counter()
    fh = open(log, "w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "cadret", "serve", "--port", str(port)],
        cwd=REPO, env=env, stdout=fh, stderr=subprocess.STDOUT,
    )
    wait_ready(proc, port, f"server (see {log})")
    return proc, time.perf_counter() - t0


JSON_HEADERS = {"content-type": "application/json"}


def encoded(body: dict) -> bytes:
    """Returns the JSON bytes of a request body, encoded once before it is timed: a client sends
    bytes it holds, and encoding per request would charge the in-box clients' json.dumps to
    the service (100k points as a list: ~130 ms here)."""
    return json.dumps(body).encode()


def percentiles(xs: list[float]) -> tuple[float, float]:
    a = np.asarray(xs) * 1000.0
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", type=Path, default=Path("/tmp/cadret-bench-service"))
    ap.add_argument("--count", type=int, default=3049)
    ap.add_argument("--requests", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1, help="CADRET_TORCH_THREADS of the server")
    ap.add_argument("--processes", type=int, default=2, help="CADRET_PROCESSES of the server")
    ap.add_argument("--workers", type=int, default=None,
                    help="CADRET_ENCODER_WORKERS of each server process (0: the encoder runs in the "
                    "event loop's thread); default: the service's default for --processes")
    ap.add_argument("--seconds", type=float, default=20.0, help="duration of each throughput run")
    ap.add_argument("--objects-per-request", default="1,8",
                    help="comma-separated objects per /retrieve call for the throughput runs")
    ap.add_argument("--rounds", type=int, default=3,
                    help="throughput rounds (every load, each between two raw measurements); medians are printed")
    ap.add_argument("--latency-only", action="store_true",
                    help="keep an existing --work cache, skip the start timings and the throughput runs")
    ap.add_argument("--warm-only", type=int, default=0, metavar="N",
                    help="only time N warm starts on an existing --work cache (median)")
    args = ap.parse_args()
    if args.workers is None:
        from service.settings import Settings

        args.workers = Settings(processes=args.processes).workers_per_process
    print(f"server: {args.processes} process(es) x {args.workers} encoder worker(s) x {args.threads} "
          f"torch thread(s); {os.cpu_count()} cores")

    from geometry import GridSpec, OrientedBox
    from readers.shapenet import read_catalog
    from readers.voxel_cache import voxelize_cad

    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    db = work / f"db-{args.count}"
    if not (db / "catalog.json").is_file():
        from synth.cads import generate_database

        t = time.perf_counter()
        generate_database(db, count=args.count, seed=0, workers=2, force=True)
        print(f"database generation ({args.count} CADs, 2 workers): {time.perf_counter() - t:.1f} s")
    cache = work / "cache"
    if not (args.warm_only or args.latency_only):
        shutil.rmtree(cache, ignore_errors=True)
    env = dict(os.environ)
    env.update(
        CADRET_CAD_ROOT=str(db), CADRET_CACHE_DIR=str(cache), CADRET_TORCH_THREADS=str(args.threads),
        CADRET_ENCODER_WORKERS=str(args.workers), CADRET_PROCESSES=str(args.processes),
        CADRET_FAISS_THREADS="1", CADRET_MAX_BATCH="64", CADRET_MAX_WAIT_MS="0", CADRET_LOG_LEVEL="warning",
    )
    env.pop("CADRET_CHECKPOINT", None)

    port = free_port()
    if args.warm_only:
        times = []
        for _ in range(args.warm_only):
            proc, t = start_server(env, port, work / "warm.log")
            stop_server(proc)
            times.append(t)
        print(f"warm start (index on disk), median of {len(times)}: {np.median(times):.2f} s "
              f"(all: {', '.join(f'{t:.2f}' for t in times)})")
        return 0
    if not args.latency_only:
        proc, cold = start_server(env, port, work / "cold.log")
        stop_server(proc)
        print(f"cold start ({args.count} CADs, empty caches): {cold:.1f} s")
    proc, warm = start_server(env, port, work / "warm.log")
    print(f"{'start' if args.latency_only else 'warm start (index on disk)'}: {warm:.2f} s")
    base = f"http://127.0.0.1:{port}"

    try:
        entries = read_catalog(db)
        vox = voxelize_cad(entries[0].mesh_path, GridSpec())
        packed = base64.b64encode(np.packbits(vox.occupancy.reshape(-1)).tobytes()).decode()
        voxel_body = {"objects": [{"voxels": {"packed": packed}, "scale": vox.scale.tolist()}], "top_k": 5}
        rng = np.random.default_rng(0)
        box = OrientedBox.from_yaw([1.0, 0.5, 2.0], vox.extents * 1.5, 0.4, up="z")
        local = (rng.random((100_000, 3)) - 0.5) * box.extents * 0.9
        pts = box.box_to_world(local).astype("<f4")
        box_json = {"center": box.center.tolist(), "extents": box.extents.tolist(), "rotation": {"yaw": 0.4, "up": "z"}}
        points_b64 = {"objects": [{"points": {"base64": base64.b64encode(pts.tobytes()).decode()}, "box": box_json}]}
        points_list = {"objects": [{"points": pts.astype(float).round(5).tolist(), "box": box_json}]}
        npy = io.BytesIO()
        np.save(npy, pts, allow_pickle=False)
        # the multipart body, encoded once as the JSON bodies are: a `request` part and the NPY part
        multipart = httpx.Request("POST", f"{base}/retrieve", files={"scan": ("scan.npy", npy.getvalue())},
                                  data={"request": json.dumps({"objects": [{"points": {"file": "scan"}, "box": box_json}]})})
        points_npy = (multipart.read(), {"content-type": multipart.headers["content-type"]})

        with httpx.Client(base_url=base, timeout=60) as http:
            for body in (voxel_body, points_b64):  # warm-up
                r = http.post("/retrieve", json=body)
                if r.status_code != 200:
                    raise RuntimeError(r.text)

            def timed(body, n):
                return alternating({"body": body}, n)["body"]

            def alternating(bodies: dict, n: int) -> dict[str, list[float]]:
                """Times n requests of each body (a dict, or (bytes, headers)), one of each in turn."""
                payloads = {k: b if isinstance(b, tuple) else (encoded(b), JSON_HEADERS) for k, b in bodies.items()}
                out = {k: [] for k in payloads}
                for _ in range(n):
                    for k, (payload, headers) in payloads.items():
                        t = time.perf_counter()
                        r = http.post("/retrieve", content=payload, headers=headers)
                        out[k].append(time.perf_counter() - t)
                        if r.status_code != 200:
                            raise RuntimeError(r.text)
                return out

            p50, p99 = percentiles(timed(voxel_body, args.requests))
            print(f"/retrieve 1 voxel object: p50 {p50:.1f} ms, p99 {p99:.1f} ms ({args.requests} requests)")
            n_pts = max(20, args.requests // 4)
            if http.post("/retrieve", content=points_npy[0], headers=points_npy[1]).status_code != 200:
                raise RuntimeError("the multipart body was refused")
            forms = alternating({"float32 base64 in JSON": points_b64, "multipart NPY part": points_npy}, n_pts)
            for form, times in forms.items():
                p50, p99 = percentiles(times)
                size = len(points_npy[0]) if "multipart" in form else len(encoded(points_b64))
                print(f"/retrieve points+box 100k points ({form}, {size / 1e6:.2f} MB): p50 {p50:.1f} ms, "
                      f"p99 {p99:.1f} ms ({n_pts}, alternating)")
            ratio = np.median(forms["float32 base64 in JSON"]) / np.median(forms["multipart NPY part"])
            print(f"base64 JSON / multipart NPY p50: {ratio:.2f}x")
            p50, p99 = percentiles(timed(points_list, max(10, n_pts // 2)))
            print(f"/retrieve points+box 100k points (JSON list): p50 {p50:.1f} ms, p99 {p99:.1f} ms ({max(10, n_pts // 2)})")
            if args.latency_only:
                return 0

        # throughput: 16 concurrent clients, N voxel objects per request
        def throughput(per_request: int) -> tuple[float, str]:
            """Returns (objects/s of 16 httpx clients, a note: mean batch and the clients' CPU)."""
            payload = encoded(dict(voxel_body, objects=voxel_body["objects"] * per_request))
            done = [0]
            lock = threading.Lock()
            stop = threading.Event()

            def client_loop():
                with httpx.Client(base_url=base, timeout=60) as c:
                    while not stop.is_set():
                        if c.post("/retrieve", content=payload, headers=JSON_HEADERS).status_code == 200:
                            with lock:
                                done[0] += per_request

            def batch_stats() -> tuple[float, float]:
                lines = stats_http.get("/metrics").text.splitlines()
                get = lambda name: float(next(ln for ln in lines if ln.startswith(name)).split()[-1])  # noqa: E731
                return get("cadret_encoder_batch_size_count"), get("cadret_encoder_batch_size_sum")

            # made before the window: a bare httpx.get builds a client and its TLS context
            # (53 ms of CPU) inside it
            stats_http = httpx.Client(base_url=base, timeout=60)
            workers = [threading.Thread(target=client_loop) for _ in range(16)]
            for w in workers:
                w.start()
            time.sleep(2.0)  # ramp up
            with lock:
                start_count, t0, cpu0 = done[0], time.perf_counter(), time.process_time()
            c0, s0 = batch_stats()
            time.sleep(args.seconds)
            with lock:
                elapsed = time.perf_counter() - t0
                served = (done[0] - start_count) / elapsed
                client_cpu = (time.process_time() - cpu0) / elapsed  # this process = the clients
            c1, s1 = batch_stats()
            stop.set()
            for w in workers:
                w.join(60)
            stats_http.close()
            mean_batch = (s1 - s0) / max(c1 - c0, 1.0)
            return served, (f" (mean encoder batch {mean_batch:.1f}; the clients used "
                            f"{100 * client_cpu:.0f}% of a core)")

        def wrk(per_request: int) -> tuple[float, str]:
            return wrk_requests_per_s(base, args.seconds, per_request) * per_request, ""

        # the raw batched encoder, in this process, on the same cores while the server idles
        import torch

        from model.checkpoint import load_checkpoint
        from model.encoder import FrozenEncoder, embed_numpy
        from service.defaults import resolve_checkpoint
        from service.settings import Settings

        loaded = load_checkpoint(resolve_checkpoint(Settings(cache_dir=cache)))
        eager = loaded.encoder.eval()
        frozen = FrozenEncoder(eager)  # what the service runs (optimised for inference on CPU)
        plain = FrozenEncoder(eager, optimize=False)
        occ = np.repeat(vox.occupancy[None], 64, axis=0)
        scale = np.repeat(vox.scale[None], 64, axis=0).astype(np.float32)
        # what the server was given: 0 workers run the encoder in each process's loop thread
        cores = args.threads * max(1, args.workers) * args.processes

        def raw_throughput(encoder, callers: int, seconds: float = 8.0) -> float:
            counts = [0] * callers
            stop = threading.Event()

            def call(i: int) -> None:
                torch.set_num_threads(cores // callers)
                embed_numpy(encoder, occ, scale, batch_size=64, device="cpu")
                while not stop.is_set():
                    embed_numpy(encoder, occ, scale, batch_size=64, device="cpu")
                    counts[i] += 64

            threads = [threading.Thread(target=call, args=(i,)) for i in range(callers)]
            for t in threads:
                t.start()
            time.sleep(1.0)  # warm-up
            start, t0 = sum(counts), time.perf_counter()
            time.sleep(seconds)
            done = (sum(counts) - start) / (time.perf_counter() - t0)
            stop.set()
            for t in threads:
                t.join()
            return done

        setups = {}
        for name, encoder in (("eager", eager), ("frozen", frozen), ("frozen, not optimised", plain)):
            for callers in sorted({1, cores}):
                setups[f"{name}, {callers} caller(s) x {cores // callers} torch thread(s)"] = (encoder, callers)
        raws = {label: raw_throughput(*setup) for label, setup in setups.items()}
        for label, value in raws.items():
            print(f"raw batched encoder (batch 64, {label}): {value:.1f} objects/s")
        best = max(raws, key=raws.get)
        print(f"best raw set-up: {best}")

        # rounds: every load, each between two measurements of the best raw set-up, and its
        # share taken of their mean. The host's speed drifts within minutes on this shared
        # machine (the raw figure moved 1,340-1,880 objects/s within one run): a raw figure
        # measured on both sides of each load follows the drift; the median over the rounds
        # is printed.
        per = [int(n) for n in args.objects_per_request.split(",")]
        loads = [(f"16 httpx clients, {n} object(s) per request", n, throughput) for n in per]
        if shutil.which("wrk"):
            loads += [(f"wrk 16 connections, {n} object(s) per request", n, wrk) for n in per]
        shares: dict[str, list[float]] = {}
        before = raw_throughput(*setups[best], seconds=6.0)
        for r in range(1, args.rounds + 1):
            for key, n, load in loads:
                served, note = load(n)
                after = raw_throughput(*setups[best], seconds=6.0)
                raw = (before + after) / 2
                shares.setdefault(key, []).append(served / raw)
                print(f"round {r}: {key}: {served:.1f} objects/s{note} = {100 * served / raw:.0f}% of raw "
                      f"{raw:.0f} (before {before:.0f}, after {after:.0f})")
                before = after
    finally:
        stop_server(proc)

    for key, values in shares.items():
        print(f"throughput share, {key}: median {100 * float(np.median(values)):.0f}% of the raw encoder "
              f"(rounds: {', '.join(f'{100 * v:.0f}%' for v in values)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
