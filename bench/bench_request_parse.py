"""Parsing a large /retrieve body: parse_request with and without the collector paused, and
the body forms of 100k points (base64 JSON against a multipart NPY part).

Usage: nice .venv/bin/python bench/bench_request_parse.py [--points 100000] [--rounds 7]

One object of --points points sent as a JSON list (~30 bytes a point), parsed by
``service.routes.retrieve.parse_request`` as the server runs it: after ``gc.collect()`` +
``gc.freeze()`` (what the app does once its index is live) and with ~0.5 M live objects of
a loaded process around it. Prints the median ms of the parse with the cyclic collector
paused (the service: bodies >= PAUSE_GC_FROM_BYTES) and left running, interleaved round by
round, the ratio, and the collections counted during one parse of each.

Then the same points as float32 base64 in JSON and as an NPY part of a multipart body, each
read the way the route reads it (the multipart body streamed in 64 KiB ASGI messages through
``service.bodies.read_multipart``), validated and decoded to the (N, 3) array the query crops
(``service.routes.retrieve.parse_body`` + ``service.query._decode_xyz``): the body's own cost
without HTTP or the encoder, interleaved round by round; medians of wall and thread CPU time
(the CPU time holds on a loaded host, where the wall time counts the waits for a core).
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
    body_forms(rng.random((args.points, 3)).astype("<f4"), box, args.rounds)
    return 0


def body_forms(pts: np.ndarray, box: dict, rounds: int) -> None:
    """Prints the median ms to read, validate and decode each body form of ``pts``."""
    import asyncio
    import base64
    import io

    import httpx
    from starlette.requests import Request

    from service import bodies, query

    b64 = json.dumps({"objects": [{"points": {"base64": base64.b64encode(pts.tobytes()).decode()}, "box": box}]}).encode()
    npy = io.BytesIO()
    np.save(npy, pts, allow_pickle=False)
    built = httpx.Request("POST", "http://x/retrieve", files={"scan": ("scan.npy", npy.getvalue())},
                          data={"request": json.dumps({"objects": [{"points": {"file": "scan"}, "box": box}]})})
    multipart, content_type = built.read(), built.headers["content-type"].encode()

    def points_of(request) -> np.ndarray:
        return query._decode_xyz(request.objects[0].points, 10_000_000, "objects[0].points")

    async def from_json() -> np.ndarray:
        return points_of(retrieve.parse_body(b64, None))

    async def from_multipart() -> np.ndarray:
        chunks = [multipart[i:i + 65536] for i in range(0, len(multipart), 65536)]

        async def receive():
            chunk = chunks.pop(0)
            return {"type": "http.request", "body": chunk, "more_body": bool(chunks)}

        scope = {"type": "http", "method": "POST", "path": "/retrieve", "headers": [(b"content-type", content_type)]}
        raw, files = await bodies.read_multipart(Request(scope, receive), 1 << 30)
        return points_of(retrieve.parse_body(raw, files))

    ways = {"float32 base64 in JSON": (from_json, len(b64)), "multipart NPY part": (from_multipart, len(multipart))}
    times: dict[str, list[float]] = {name: [] for name in ways}
    cpu: dict[str, list[float]] = {name: [] for name in ways}

    async def timed() -> None:
        # one event loop for every round, as in the server (asyncio.run alone costs ~100 ms here)
        np.testing.assert_array_equal(await from_json(), await from_multipart())  # the same points either way
        for _ in range(rounds):
            for name, (read, _) in ways.items():
                start, start_cpu = time.perf_counter(), time.thread_time()
                await read()
                times[name].append(time.perf_counter() - start)
                cpu[name].append(time.thread_time() - start_cpu)

    asyncio.run(timed())
    ms = {name: 1e3 * statistics.median(ts) for name, ts in times.items()}
    cpu_ms = {name: 1e3 * statistics.median(ts) for name, ts in cpu.items()}
    for name, (_, size) in ways.items():
        print(f"{len(pts):,} points, {name} ({size / 1e6:.2f} MB): read + validate + decode median "
              f"{ms[name]:.2f} ms (CPU {cpu_ms[name]:.2f} ms)")
    first, second = ways
    print(f"base64 JSON / multipart NPY: {ms[first] / ms[second]:.2f}x (CPU {cpu_ms[first] / cpu_ms[second]:.2f}x)")


if __name__ == "__main__":
    raise SystemExit(main())
