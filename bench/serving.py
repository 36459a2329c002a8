"""What the service benchmarks share: a free port, waiting for a started server to be ready,
stopping it, and one wrk run against POST /retrieve (bench/wrk_retrieve.sh)."""

from __future__ import annotations

import socket
import subprocess
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_ready(proc: subprocess.Popen, port: int, what: str, timeout: float | None = None) -> None:
    """Returns once ``GET /health/ready`` on ``port`` answers 200; RuntimeError (naming
    ``what``) when the process exits first or ``timeout`` seconds pass."""
    url = f"http://127.0.0.1:{port}/health/ready"
    deadline = None if timeout is None else time.monotonic() + timeout
    # one client for all polls: each `httpx.get` builds a client and its TLS context, 53 ms of
    # CPU here, which at 50 polls a second took most of a core from the starting server
    with httpx.Client(timeout=1.0) as client:
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"{what} exited ({proc.returncode})")
            try:
                if client.get(url).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            if deadline is not None and time.monotonic() > deadline:
                raise RuntimeError(f"{what} not ready after {timeout:.0f} s")
            time.sleep(0.02)


def stop_server(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()


def wrk_requests_per_s(base: str, seconds: float, objects: int, connections: int = 16) -> float:
    """Returns wrk's requests/s of POST /retrieve with ``objects`` voxel objects per request."""
    out = subprocess.run(
        ["bash", str(REPO / "bench" / "wrk_retrieve.sh"), base, str(connections), str(int(seconds)), str(objects)],
        capture_output=True, text=True, check=True,
    ).stdout
    return float(next(ln for ln in out.splitlines() if ln.startswith("Requests/sec:")).split()[1])
