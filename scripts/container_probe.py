#!/usr/bin/env python3
"""HTTP probes for scripts/container_check.sh, standard library only (runs on the host).

    container_probe.py wait --port P --timeout S [--stall S] [--alive-cmd CMD]
        polls GET /health/live and /health/ready until ready answers 200; exits 1 on
        timeout, when the service reports a startup error, when its startup message (stage
        and progress) stays the same for --stall seconds, or when CMD (a command printing
        "true" while the container runs) says the container stopped.
    container_probe.py retrieve --port P --out FILE
        one POST /retrieve with a 32^3 voxel grid (a box-shaped solid, bit-packed base64,
        with its scale); checks the answer's shape, prints a summary, saves it to FILE.
    container_probe.py versions --port P --token-file FILE
        GET /index/versions with the admin token read from FILE; checks that exactly one
        version is live and that it is the one /health/ready serves.
    container_probe.py same A.json B.json
        exits 1 unless two saved answers give the same CAD ids in the same order.
    container_probe.py burst --port P --requests N [--threads T] [--version V]
        N POST /retrieve from T threads; exits 1 unless every answer is 200 (and names index
        version V when given); prints the status counts and the p50 / max latency.
"""

from __future__ import annotations

import argparse
import base64
import json
import math
import shlex
import subprocess
import sys
import time
import urllib.error
import urllib.request

RESOLUTION = 32  # GridSpec default of geometry/ (R); the inner R - 2P voxels hold the box
PADDING = 2


def _get(url: str, timeout: float) -> tuple[int, str]:
    """GET url -> (status, body); status 0 when nothing answers."""
    try:
        with urllib.request.urlopen(url, timeout=timeout) as response:
            return response.status, response.read().decode("utf-8", "replace")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode("utf-8", "replace")
    except (urllib.error.URLError, OSError):
        return 0, ""


def wait(port: int, timeout: float, stall: float, alive_cmd: str | None) -> int:
    """Polls until /health/ready is 200; prints when liveness first answers."""
    base = f"http://127.0.0.1:{port}"
    start = time.monotonic()
    live_seen = False
    last_note = 0.0
    last_body, last_change = "", start
    while time.monotonic() - start < timeout:
        if alive_cmd:
            state = subprocess.run(shlex.split(alive_cmd), capture_output=True, text=True)
            if state.stdout.strip() != "true":
                print(f"wait: the container stopped ({state.stdout.strip() or state.stderr.strip()})")
                return 1
        if not live_seen and _get(base + "/health/live", 2)[0] == 200:
            live_seen = True
            print(f"wait: /health/live 200 after {time.monotonic() - start:.1f} s")
        status, body = _get(base + "/health/ready", 2)
        if status == 200:
            print(f"wait: /health/ready 200 after {time.monotonic() - start:.1f} s: {body[:200]}")
            return 0
        if status == 503 and '"startup failed' in body:
            # the service reports a terminal startup error: waiting longer cannot help
            print(f"wait: the service failed to start: {body[:600]}")
            return 1
        if body != last_body:
            last_body, last_change = body, time.monotonic()
        elif status == 503 and time.monotonic() - last_change > stall:
            print(f"wait: startup stalled: the same answer for {stall:.0f} s: {body[:300]}")
            return 1
        if time.monotonic() - last_note > 30:
            last_note = time.monotonic()
            print(f"wait: {time.monotonic() - start:.0f} s, /health/ready -> {status or 'no answer'} {body[:160]}")
        time.sleep(1.0)
    print(f"wait: /health/ready not 200 within {timeout:.0f} s")
    return 1


def box_grid(extents: tuple[float, float, float]) -> tuple[str, list[float]]:
    """A solid box filling the inner grid (the box frame's anisotropic filling).

    Returns the (R, R, R) [x, y, z] occupancy bit-packed in C order (np.packbits order:
    the first voxel is the most significant bit of byte 0), base64-encoded, and the unit
    scale vector extents / ||extents||.
    """
    inner = range(PADDING, RESOLUTION - PADDING)
    bits = bytearray(RESOLUTION**3 // 8)
    for x in inner:
        for y in inner:
            for z in inner:
                flat = (x * RESOLUTION + y) * RESOLUTION + z
                bits[flat // 8] |= 0x80 >> (flat % 8)
    norm = math.sqrt(sum(e * e for e in extents))
    return base64.b64encode(bytes(bits)).decode("ascii"), [e / norm for e in extents]


def retrieve(port: int, out: str, top_k: int = 5) -> int:
    """One POST /retrieve with a voxel object; prints and saves a summary."""
    packed, scale = box_grid((1.2, 0.75, 0.6))  # a table-like slab
    body = {
        "objects": [{"voxels": {"packed": packed}, "resolution": RESOLUTION, "scale": scale}],
        "top_k": top_k,
    }
    request = urllib.request.Request(
        f"http://127.0.0.1:{port}/retrieve", data=json.dumps(body).encode(), method="POST",
        headers={"Content-Type": "application/json"})
    start = time.monotonic()
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            status, text = response.status, response.read().decode()
    except urllib.error.HTTPError as exc:
        status, text = exc.code, exc.read().decode("utf-8", "replace")
    elapsed_ms = (time.monotonic() - start) * 1000
    print(f"retrieve: POST /retrieve -> {status} in {elapsed_ms:.0f} ms")
    if status != 200:
        print(f"retrieve: body: {text[:2000]}")
        return 1
    answer = json.loads(text)
    results = answer.get("results")
    if not isinstance(results, list) or len(results) != 1:
        print(f"retrieve: expected 'results' with one entry, got: {text[:2000]}")
        return 1
    matches = results[0].get("matches") if isinstance(results[0], dict) else None
    if not isinstance(matches, list) or not 1 <= len(matches) <= top_k:
        print(f"retrieve: expected 1..{top_k} matches, got: {text[:2000]}")
        return 1
    version = answer.get("index_version")
    print(f"retrieve: index version {version}, {len(matches)} matches:")
    for match in matches:
        transform = match.get("transform")
        shape = f"{len(transform)}x{len(transform[0])}" if transform else "none"
        print(f"    rank {match.get('rank')}: {match.get('cad_id')} ({match.get('category')}) "
              f"score {match.get('score'):.4f} transform {shape}")
    scores = [m["score"] for m in matches]
    if scores != sorted(scores, reverse=True) or not all(-1.0001 <= s <= 1.0001 for s in scores):
        print("retrieve: scores are not cosines in decreasing order")
        return 1
    with open(out, "w") as handle:
        json.dump({"index_version": version, "matches": matches}, handle)
    return 0


def _retrieve_once(port: int, body: bytes) -> tuple[int, str | None, float]:
    request = urllib.request.Request(f"http://127.0.0.1:{port}/retrieve", data=body, method="POST",
                                     headers={"Content-Type": "application/json"})
    start = time.monotonic()
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            status, version = response.status, json.loads(response.read()).get("index_version")
    except urllib.error.HTTPError as exc:
        status, version = exc.code, None
    except OSError:
        status, version = 0, None  # refused or dropped: no HTTP answer at all
    return status, version, (time.monotonic() - start) * 1000


def burst(port: int, requests: int, threads: int, version: str | None) -> int:
    """Sends `requests` one-object retrievals from `threads` threads; all must answer 200."""
    from collections import Counter
    from concurrent.futures import ThreadPoolExecutor

    packed, scale = box_grid((1.2, 0.75, 0.6))
    body = json.dumps({"objects": [{"voxels": {"packed": packed}, "resolution": RESOLUTION, "scale": scale}],
                       "top_k": 5}).encode()
    with ThreadPoolExecutor(threads) as pool:
        answers = list(pool.map(lambda _: _retrieve_once(port, body), range(requests)))
    statuses = Counter(a[0] for a in answers)
    versions = Counter(a[1] for a in answers if a[0] == 200)
    ms = sorted(a[2] for a in answers)
    print(f"burst: {requests} POST /retrieve from {threads} threads: statuses {dict(statuses)}, "
          f"versions {dict(versions)}, p50 {ms[len(ms) // 2]:.0f} ms, max {ms[-1]:.0f} ms")
    if statuses.get(200, 0) != requests:
        return 1
    return 0 if version is None or set(versions) == {version} else 1


def processes(port: int, expect: int, tries: int = 60) -> int:
    """Counts the server processes answering /health/ready (a new connection each time)."""
    pids = set()
    for _ in range(tries):
        status, text = _get(f"http://127.0.0.1:{port}/health/ready", 5)
        if status == 200:
            pids.add(json.loads(text).get("pid"))
        if len(pids) >= expect:
            break
    print(f"processes: {len(pids)} server process(es) answered /health/ready: pids {sorted(pids)}")
    return 0 if len(pids) >= expect else 1


def versions(port: int, token_file: str) -> int:
    """Lists the index versions as the admin (the token the service read from its file)."""
    with open(token_file) as handle:
        token = handle.read().strip()
    request = urllib.request.Request(f"http://127.0.0.1:{port}/index/versions",
                                     headers={"Authorization": f"Bearer {token}"})
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            listed = json.load(response)
    except urllib.error.HTTPError as exc:
        print(f"versions: {exc.code} {exc.read()[:300]!r}")
        return 1
    live = [v["version"] for v in listed["versions"] if v["live"]]
    status, text = _get(f"http://127.0.0.1:{port}/health/ready", 5)
    served = json.loads(text).get("index_version") if status == 200 else None
    print(f"versions: {listed['count']} stored, live {live}, served {served}")
    return 0 if len(live) == 1 and live[0] == served else 1


def same(path_a: str, path_b: str) -> int:
    """Compares the CAD ids of two saved answers."""
    ids = []
    for path in (path_a, path_b):
        with open(path) as handle:
            ids.append([m["cad_id"] for m in json.load(handle)["matches"]])
    if ids[0] != ids[1]:
        print(f"same: answers differ: {ids[0]} vs {ids[1]}")
        return 1
    print(f"same: both starts answer {ids[0]}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="verb", required=True)
    p_wait = sub.add_parser("wait")
    p_wait.add_argument("--port", type=int, required=True)
    p_wait.add_argument("--timeout", type=float, default=900)
    p_wait.add_argument("--stall", type=float, default=600)
    p_wait.add_argument("--alive-cmd")
    p_retrieve = sub.add_parser("retrieve")
    p_retrieve.add_argument("--port", type=int, required=True)
    p_retrieve.add_argument("--out", required=True)
    p_proc = sub.add_parser("processes")
    p_proc.add_argument("--port", type=int, required=True)
    p_proc.add_argument("--expect", type=int, default=1)
    p_versions = sub.add_parser("versions")
    p_versions.add_argument("--port", type=int, required=True)
    p_versions.add_argument("--token-file", required=True)
    p_burst = sub.add_parser("burst")
    p_burst.add_argument("--port", type=int, required=True)
    p_burst.add_argument("--requests", type=int, default=50)
    p_burst.add_argument("--threads", type=int, default=4)
    p_burst.add_argument("--version", default=None)
    p_same = sub.add_parser("same")
    p_same.add_argument("a")
    p_same.add_argument("b")
    args = parser.parse_args(argv)
    if args.verb == "wait":
        return wait(args.port, args.timeout, args.stall, args.alive_cmd)
    if args.verb == "retrieve":
        return retrieve(args.port, args.out)
    if args.verb == "processes":
        return processes(args.port, args.expect)
    if args.verb == "versions":
        return versions(args.port, args.token_file)
    if args.verb == "burst":
        return burst(args.port, args.requests, args.threads, args.version)
    return same(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())
