"""Slowloris probe: do silent, partial-header and partial-body connections get closed, and do
other clients still get served meanwhile? (issue #21 F5)

    .venv/bin/python bench/probe_slowloris.py [--connections 500] [--wait 45] [--processes 1]
        [--repo DIR] [--cads DIR --cache DIR]

Starts a real `cadret serve` from ``--repo`` (default this checkout: run it with another
checkout's folder to measure before/after), opens ``--connections`` connections of each kind:
silent (nothing sent), partial header (a request line and half a header, then nothing),
partial body (complete headers announcing 1,000 bytes, 13 sent), and watches for ``--wait``
seconds when the server closes each one and what it sent, while /health/live is probed every
50 ms. Prints per kind: closed / open, seconds to close (median, max), the statuses answered.
"""

from __future__ import annotations

import argparse
import os
import selectors
import socket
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

KINDS = {
    "silent": b"",
    "partial header": b"GET /health/live HTTP/1.1\r\nHost: probe\r\nX-Slow: ",
    "partial body": (b"POST /retrieve HTTP/1.1\r\nHost: probe\r\nContent-Type: application/json\r\n"
                     b"Content-Length: 1000\r\n\r\n{\"objects\": ["),
}


def server_env(args) -> dict:
    env = dict(os.environ, CADRET_PROCESSES=str(args.processes), CADRET_LOG_LEVEL="warning")
    if args.cads is not None:
        env["CADRET_CAD_ROOT"] = str(args.cads)
    if args.cache is not None:
        env["CADRET_CACHE_DIR"] = str(args.cache)
    return env


def probe_live(base: str, stop: threading.Event, out: list) -> None:
    with httpx.Client(base_url=base, timeout=30) as c:
        while not stop.is_set():
            t = time.perf_counter()
            try:
                ok = c.get("/health/live").status_code == 200
            except httpx.HTTPError:
                ok = False
            out.append((time.perf_counter() - t, ok))
            time.sleep(0.05)


def attack(port: int, count: int, wait: float) -> dict[str, list]:
    """Opens ``count`` connections of each kind; returns kind -> [(seconds to close or None,
    first bytes answered)]."""
    sel = selectors.DefaultSelector()
    conns = []
    for kind, payload in KINDS.items():
        for _ in range(count):
            sock = socket.create_connection(("127.0.0.1", port), timeout=10)
            if payload:
                sock.sendall(payload)
            sock.setblocking(False)
            state = {"kind": kind, "opened": time.monotonic(), "closed": None, "data": b""}
            conns.append((sock, state))
            sel.register(sock, selectors.EVENT_READ, state)
    end = time.monotonic() + wait
    open_count = len(conns)
    while open_count and time.monotonic() < end:
        for key, _ in sel.select(timeout=0.2):
            state = key.data
            try:
                chunk = key.fileobj.recv(65536)
            except (ConnectionResetError, BrokenPipeError):
                chunk = b""
            except BlockingIOError:
                continue
            if chunk:
                state["data"] += chunk
                continue
            state["closed"] = time.monotonic() - state["opened"]
            sel.unregister(key.fileobj)
            open_count -= 1
    results: dict[str, list] = {k: [] for k in KINDS}
    for sock, state in conns:
        results[state["kind"]].append((state["closed"], state["data"][:12].decode("latin-1")))
        sock.close()
    return results


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--connections", type=int, default=500, help="connections of each kind")
    ap.add_argument("--wait", type=float, default=45.0, help="seconds to watch them")
    ap.add_argument("--processes", type=int, default=1)
    ap.add_argument("--repo", type=Path, default=REPO, help="the checkout whose server runs")
    ap.add_argument("--cads", type=Path, default=None, help="CADRET_CAD_ROOT (default: the embedded database)")
    ap.add_argument("--cache", type=Path, default=None, help="CADRET_CACHE_DIR")
    args = ap.parse_args()
    port = free_port()
    env = server_env(args)
    env["PYTHONPATH"] = str(args.repo)
    proc = subprocess.Popen([sys.executable, "-m", "cadret", "serve", "--port", str(port)], cwd=args.repo, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        wait_ready(proc, port, "server", timeout=900)
        stop, live = threading.Event(), []
        prober = threading.Thread(target=probe_live, args=(base, stop, live))
        prober.start()
        results = attack(port, args.connections, args.wait)
        stop.set()
        prober.join()
    finally:
        stop_server(proc)
    print(f"server from {args.repo}, {args.processes} process(es), {args.connections} connections of each kind, "
          f"watched {args.wait:.0f} s")
    for kind, rows in results.items():
        closed = [t for t, _ in rows if t is not None]
        answers = sorted({d.split(" ")[1] if d.startswith("HTTP/") else (d or "-") for _, d in rows})
        when = (f"closed after median {np.median(closed):.1f} s, max {max(closed):.1f} s" if closed else "none closed")
        print(f"  {kind:15s} {len(closed):4d} closed, {len(rows) - len(closed):4d} still open; {when}; answered {answers}")
    lat = np.array([t for t, _ in live]) * 1e3
    failed = sum(1 for _, ok in live if not ok)
    print(f"  /health/live meanwhile: {len(live)} probes, {failed} failed, p50 {np.median(lat):.1f} ms, "
          f"p99 {np.percentile(lat, 99):.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
