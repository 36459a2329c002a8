"""SIGTERM under load: are the requests in flight when `cadret serve` is told to stop all
answered, and how long does it take to exit? (issue #21 F6, F12)

    .venv/bin/python bench/probe_sigterm.py [--processes 1 2] [--requests 48] [--rounds 3]
        [--objects 4] [--stalled 1] [--repo DIR] [--cads DIR --cache DIR]

Each round starts a real `cadret serve` from ``--repo`` (default this checkout; another
checkout's folder measures before/after), opens ``--stalled`` uploads that stop half-way,
writes ``--requests`` complete POST /retrieve requests (``--objects`` voxel objects each, one
connection each), then sends SIGTERM to the server's main process and reads every answer.
A request counts as lost when its connection gives no complete HTTP answer. Prints per
process count: requests answered 200 / lost over all rounds, and the seconds from SIGTERM to
exit (median, max).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.serving import free_port, wait_ready  # noqa: E402


def request_bytes(objects: int) -> bytes:
    rng = np.random.default_rng(0)
    objs = [{"voxels": {"indices": rng.integers(0, 32, size=(300, 3)).tolist()}, "scale": [1.0, 0.6, 0.4]}
            for _ in range(objects)]
    body = json.dumps({"objects": objs, "top_k": 5}).encode()
    head = (f"POST /retrieve HTTP/1.1\r\nHost: probe\r\nContent-Type: application/json\r\n"
            f"Connection: close\r\nContent-Length: {len(body)}\r\n\r\n").encode()
    return head + body


def read_answer(sock: socket.socket, out: list, i: int) -> None:
    """Reads until the server closes; stores the status, or None when no complete answer came."""
    data = b""
    try:
        while chunk := sock.recv(65536):
            data += chunk
    except OSError:
        pass
    head, sep, body = data.partition(b"\r\n\r\n")
    status = None
    if sep and head.startswith(b"HTTP/1.1 "):
        length = next((int(line.split(b":")[1]) for line in head.split(b"\r\n")
                       if line.lower().startswith(b"content-length:")), None)
        if length is None or len(body) >= length:
            status = int(head.split(b" ")[1])
    out[i] = status


def one_round(args, processes: int, payload: bytes) -> tuple[list, float, int]:
    port = free_port()
    env = dict(os.environ, CADRET_PROCESSES=str(processes), CADRET_LOG_LEVEL="warning", PYTHONPATH=str(args.repo))
    if args.cads is not None:
        env["CADRET_CAD_ROOT"] = str(args.cads)
    if args.cache is not None:
        env["CADRET_CACHE_DIR"] = str(args.cache)
    proc = subprocess.Popen([sys.executable, "-m", "cadret", "serve", "--port", str(port)], cwd=args.repo, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    try:
        wait_ready(proc, port, "server", timeout=900)
        time.sleep(1.0 if processes > 1 else 0.2)  # every process listening, not only the first ready
        stalled = []
        for _ in range(args.stalled):
            s = socket.create_connection(("127.0.0.1", port), timeout=60)
            s.sendall(payload[: len(payload) // 2])  # stops half-way and never sends the rest
            stalled.append(s)
        socks = [socket.create_connection(("127.0.0.1", port), timeout=120) for _ in range(args.requests)]
        for s in socks:
            s.sendall(payload)
        statuses: list = [None] * len(socks)
        readers = [threading.Thread(target=read_answer, args=(s, statuses, i)) for i, s in enumerate(socks)]
        for r in readers:
            r.start()
        sent = time.monotonic()
        proc.send_signal(15)
        try:
            proc.wait(120)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        exit_s = time.monotonic() - sent
        for r in readers:
            r.join(30)
        for s in socks + stalled:
            s.close()
        return statuses, exit_s, proc.returncode
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--processes", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--requests", type=int, default=48)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--objects", type=int, default=4, help="voxel objects per request")
    ap.add_argument("--stalled", type=int, default=1, help="uploads that stall half-way")
    ap.add_argument("--repo", type=Path, default=REPO, help="the checkout whose server runs")
    ap.add_argument("--cads", type=Path, default=None, help="CADRET_CAD_ROOT (default: the embedded database)")
    ap.add_argument("--cache", type=Path, default=None, help="CADRET_CACHE_DIR")
    args = ap.parse_args()
    payload = request_bytes(args.objects)
    print(f"server from {args.repo}: {args.requests} requests in flight ({args.objects} objects each), "
          f"{args.stalled} stalled upload(s), {args.rounds} round(s)")
    for processes in args.processes:
        ok = lost = other = 0
        exits, codes = [], []
        for _ in range(args.rounds):
            statuses, exit_s, code = one_round(args, processes, payload)
            ok += sum(s == 200 for s in statuses)
            lost += sum(s is None for s in statuses)
            other += sum(s not in (None, 200) for s in statuses)
            exits.append(exit_s)
            codes.append(code)
        print(f"  {processes} process(es): {ok} answered 200, {other} other statuses, {lost} lost of "
              f"{args.requests * args.rounds}; exit after SIGTERM median {np.median(exits):.1f} s, "
              f"max {max(exits):.1f} s; exit statuses {sorted(set(codes))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
