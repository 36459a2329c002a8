"""Reliability against killed processes, slow clients and shutdowns (issue #21): what the
service cleans at startup, its read deadlines and its bounded, draining shutdown."""

from __future__ import annotations

import io
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest


def test_startup_removes_what_killed_writers_left_in_the_store(make_client, make_settings):
    from index.store import IndexStore

    store = IndexStore(make_settings().index_dir)
    live = store.current_version()
    tmp = store.versions_dir / f".tmp-{live}"  # a save killed while writing its files
    shutil.copytree(store.versions_dir / live, tmp)
    orphan = "29990101T000000000000Z-orphan"  # a rebuild killed before it moved CURRENT
    shutil.copytree(store.versions_dir / live, store.versions_dir / orphan)
    later = time.time() + 5
    os.utime(store.versions_dir / orphan, (later, later))
    client = make_client()
    assert client.get("/index").json()["version"] == live
    assert store.list_versions() == [live]
    assert not list(store.versions_dir.glob(".tmp-*"))


# ------------------------------------------------------------------ read deadlines (F5)
def _connect(base: str) -> socket.socket:
    host, port = base.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)), timeout=10)
    return sock


def _read_until_closed(sock: socket.socket, limit: float) -> tuple[bytes, float]:
    """Returns what the server sent before closing, and after how many seconds it closed."""
    start = time.monotonic()
    sock.settimeout(limit)
    data = b""
    try:
        while chunk := sock.recv(65536):
            data += chunk
    except TimeoutError:
        raise AssertionError(f"still open after {limit} s (got {data[:200]!r})") from None
    except ConnectionResetError:
        pass
    return data, time.monotonic() - start


def _request_head(length: int) -> bytes:
    return (f"POST /retrieve HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\n"
            f"Content-Length: {length}\r\n\r\n").encode()


def test_silent_and_partial_header_connections_are_closed_at_the_header_deadline(make_live_server):
    base = make_live_server(as_served=True, header_timeout_s=0.5, body_timeout_s=5.0)
    silent, partial = _connect(base), _connect(base)
    partial.sendall(b"GET /health/live HTTP/1.1\r\nHost: t\r\nX-Slow: ")
    with httpx.Client(base_url=base, timeout=5) as http:
        assert http.get("/health/live").status_code == 200  # the others are served meanwhile
    for sock in (silent, partial):
        data, seconds = _read_until_closed(sock, 5.0)
        assert data == b"" and seconds < 2.0
        sock.close()


def test_a_keep_alive_connection_that_stalls_its_next_headers_is_closed(make_live_server):
    # a 1 s deadline against requests 0.3 s apart: a slow answer on a loaded machine keeps 0.7 s of margin
    base = make_live_server(as_served=True, header_timeout_s=1.0, body_timeout_s=5.0)
    sock = _connect(base)
    sock.sendall(b"GET /health/live HTTP/1.1\r\nHost: t\r\n\r\n")
    first = sock.recv(65536)
    assert first.startswith(b"HTTP/1.1 200")
    for _ in range(5):  # each response restarts the deadline: 1.5 s of requests 0.3 s apart go on ...
        time.sleep(0.3)
        sock.sendall(b"GET /health/live HTTP/1.1\r\nHost: t\r\n\r\n")
        assert sock.recv(65536).startswith(b"HTTP/1.1 200")
    sock.sendall(b"GET /health/live HTTP/1.1\r\nHost: t\r\n\r\nGET /health/live HTTP/1.1\r\nHost")
    data, seconds = _read_until_closed(sock, 5.0)  # ... a stalled one is not
    assert data.startswith(b"HTTP/1.1 200") and data.count(b"HTTP/1.1") == 1 and seconds < 3.0
    sock.close()


def test_a_partial_body_gets_a_408_at_the_body_deadline(make_live_server):
    base = make_live_server(as_served=True, header_timeout_s=5.0, body_timeout_s=0.5)
    sock = _connect(base)
    sock.sendall(_request_head(1000) + b'{"objects": [')
    data, seconds = _read_until_closed(sock, 5.0)
    head, _, body = data.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 408") and b"connection: close" in head.lower()
    error = json.loads(body)["error"]
    assert error["status"] == 408 and error["code"] == "body_timeout" and "CADRET_BODY_TIMEOUT_S" in error["message"]
    assert 0.4 < seconds < 2.0
    sock.close()


def test_a_body_sent_in_pieces_within_the_deadline_is_answered(make_live_server):
    base = make_live_server(as_served=True, header_timeout_s=5.0, body_timeout_s=2.0)
    body = json.dumps({"objects": [{"voxels": {"indices": [[1, 1, 1]]}, "scale": [1, 1, 1]}], "top_k": 2}).encode()
    sock = _connect(base)
    sock.sendall(_request_head(len(body)) + body[:10])
    time.sleep(0.3)
    sock.sendall(body[10:])
    sock.settimeout(10)
    reply = sock.recv(65536)
    assert reply.startswith(b"HTTP/1.1 200"), reply[:300]
    sock.close()


# ------------------------------------------------------------------ admin bodies (F11)
TOKEN = "rel-token"


def test_admin_bodies_are_read_after_the_token_and_non_utf8_is_malformed_json(make_client):
    client = make_client(admin_token=TOKEN)
    for raw in (b"\xff\xfe{", b"{not json", b'{"cad_root": 5}'):
        for headers in ({}, {"Authorization": "Bearer wrong"}):
            r = client.post("/index/rebuild", content=raw, headers={"content-type": "application/json", **headers})
            assert r.status_code == 401, (raw, headers, r.text)  # no hint from the body without the token
            assert r.json()["error"]["code"] == "unauthorized"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    r = client.post("/index/rebuild", content=b"\xff\xfe{", headers=auth)
    assert r.status_code == 422 and r.json()["error"]["code"] == "malformed_json"
    assert r.json()["error"]["field"] == "body" and "UTF-8" in r.json()["error"]["message"]
    r = client.post("/index/rebuild", content=b'{"cad_root": 5}', headers=auth)
    assert r.status_code == 422 and r.json()["error"]["field"] == "cad_root"
    r = client.post("/index/rebuild", content=b'{"index_type": "flat", "extra": 1}', headers=auth)
    assert r.status_code == 422 and r.json()["error"]["field"] == "extra"
    for field in ("cad_root", "checkpoint"):  # schemathesis found this one: a 500 from expanduser
        r = client.post("/index/rebuild", json={field: "~no-such-user-here/x"}, headers=auth)
        assert r.status_code == 422 and r.json()["error"]["field"] == field, r.text


# ------------------------------------------------------------------ shutdown (F6, F12)
REPO = Path(__file__).resolve().parents[2]


def _post_bytes(body: dict) -> bytes:
    raw = json.dumps(body).encode()
    return (f"POST /retrieve HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\nConnection: close\r\n"
            f"Content-Length: {len(raw)}\r\n\r\n").encode() + raw


def _wait_ready(proc: subprocess.Popen, base: str, timeout: float = 120.0, processes: int = 1) -> None:
    """Waits until ``processes`` server processes (told apart by the ``pid`` /health/ready
    names, as test_session.py's ready_pids does) have each answered ready; a new connection
    per probe, since the kernel picks the process of each."""
    deadline = time.monotonic() + timeout
    pids: set[int] = set()
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            with httpx.Client(timeout=2) as http:
                r = http.get(base + "/health/ready")
            if r.status_code == 200:
                pids.add(int(r.json()["pid"]))
                if len(pids) >= processes:
                    return
                continue
        except httpx.HTTPError:
            pass
        time.sleep(0.05)
    raise AssertionError(f"cadret serve not ready: {len(pids)} of {processes} processes (exit status {proc.poll()})")


def _status(sock: socket.socket) -> int | None:
    """Reads one answer to its end (the server closes); its status, None when none came whole."""
    data = b""
    try:
        while chunk := sock.recv(65536):
            data += chunk
    except OSError:
        return None
    head, sep, body = data.partition(b"\r\n\r\n")
    length = [int(ln.split(b":")[1]) for ln in head.split(b"\r\n") if ln.lower().startswith(b"content-length:")]
    if not sep or not head.startswith(b"HTTP/1.1 ") or (length and len(body) < length[0]):
        return None
    return int(head.split(b" ")[1])


@pytest.mark.slow
@pytest.mark.parametrize("processes", [1, 2])
def test_sigterm_answers_every_request_sent_and_exits_within_its_bound(
        processes, cad_db, checkpoint_dir, cache_dir, helpers, db_ids, tmp_path):
    """F6 / F12: a stalled upload held a 1-process server past SIGTERM, and 2 processes lost
    7 of 48 requests in flight (the listener closed on queued connections)."""
    from concurrent.futures import ThreadPoolExecutor

    from service.settings import Settings
    from service.supervisor import stop_seconds

    port = helpers.free_port()
    env = dict(os.environ, CADRET_CAD_ROOT=str(cad_db), CADRET_CHECKPOINT=str(checkpoint_dir),
               CADRET_CACHE_DIR=str(cache_dir), CADRET_TORCH_THREADS="1", CADRET_LOG_LEVEL="warning",
               CADRET_DRAIN_S="0.5", CADRET_SHUTDOWN_GRACE_S="8", CADRET_BODY_TIMEOUT_S="60",
               CADRET_PROCESSES=str(processes))
    env.pop("PROMETHEUS_MULTIPROC_DIR", None)
    bound = stop_seconds(Settings(drain_s=0.5, shutdown_grace_s=8.0))
    log = open(tmp_path / "serve.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "cadret", "serve", "--port", str(port)],
                            cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        _wait_ready(proc, f"http://127.0.0.1:{port}", processes=processes)
        vox = helpers.cad_voxels(cad_db, db_ids[5])
        request = _post_bytes({"objects": [helpers.packed_object(vox.occupancy, vox.scale)], "top_k": 3})
        stalled = socket.create_connection(("127.0.0.1", port), timeout=30)
        stalled.sendall(request[: len(request) - 100])  # never finishes its body
        socks = [socket.create_connection(("127.0.0.1", port), timeout=60) for _ in range(48)]
        for sock in socks:
            sock.sendall(request)
        with ThreadPoolExecutor(48) as pool:
            answers = [pool.submit(_status, sock) for sock in socks]
            sent = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            proc.wait(bound + 10)
            exit_s = time.monotonic() - sent
            statuses = [a.result(timeout=30) for a in answers]
            stalled_status = _status(stalled)
        for sock in socks + [stalled]:
            sock.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()
    assert statuses == [200] * 48, statuses
    assert proc.returncode == 0, (tmp_path / "serve.log").read_text()[-2000:]
    assert stalled_status == 503 and exit_s < bound + 2.0, exit_s  # cancelled at the grace, told so


# ------------------------------------------------------------------ found by the probes (F2)
@pytest.mark.parametrize(("obj", "field"), [
    ({"voxels": {"indices": [[0, 0, 0]]}, "scale": [1e-320, 1.0, 1.0]}, "objects[0].scale"),
    ({"voxels": {"indices": [[0, 0, 0]]}, "box": {"center": [0, 0, 0], "extents": [1e-320, 1.0, 1.0]}},
     "objects[0].box"),
    ({"mesh": {"vertices": [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], "faces": [[0, 1, 2]]},
      "box": {"center": [0, 0, 0], "extents": [1e-320, 1.0, 1.0]}}, "objects[0].mesh"),
    ({"mesh": {"vertices": [[-1000, -1000, 0], [1000, -1000, 0], [0, 1000, 0]], "faces": [[0, 1, 2]]},
      "box": {"center": [0, 0, 0], "extents": [1.0, 1.0, 1.0]}}, "objects[0].mesh"),
])
def test_proportions_beyond_float32_and_oversized_mesh_samples_are_422s(client, obj, field):
    """The extreme-number fuzzer's finds: a scale ratio of 1e-320 underflowed to a zero extent
    (500); a tiny box made a mesh's sample count infinite (500); a huge triangle through a
    small box asked for 3e9 samples."""
    r = client.post("/retrieve", json={"objects": [obj], "top_k": 1})
    assert r.status_code == 422 and r.json()["error"]["field"] == field, r.text


# ------------------------------------------------------------------ batch isolation (F1)
POISON = [  # bodies that once failed a whole micro-batch or answered 500 (issue #21 F1, F2)
    {"objects": [{"voxels": {"indices": [[1, 1, 1]]}, "box": {"center": [0, 0, 0], "extents": [1e-300] * 3}}]},
    {"objects": [{"voxels": {"indices": [[1, 1, 1]]}, "scale": [1e-320, 1e-320, 1e-320]}]},
    {"objects": [{"voxels": {"indices": [[10**31, 0, 0]]}, "scale": [1, 1, 1]}]},
    {"objects": [{"points": [[0, 0, 0]] * 30, "box": {"center": [0, 0, 0], "extents": [1e-320] * 3}}]},
    {"objects": [{"voxels": {"indices": [[1, 1, 1]]}, "scale": [1e200, 1e200, 1e200]}]},
]


@pytest.mark.slow
def test_hostile_requests_never_fail_their_batch_neighbours(make_live_server, cad_db, db_ids, helpers):
    """50 hostile and 200 valid requests at once (the issue's mix of 1 to 4), micro-batched
    together: every valid one is answered right (its CAD first), no answer is a 5xx."""
    from concurrent.futures import ThreadPoolExecutor

    base = make_live_server(as_served=True, max_wait_ms=5.0)
    valid = {}
    for cad in db_ids[:6]:
        vox = helpers.cad_voxels(cad_db, cad)
        valid[cad] = {"objects": [helpers.packed_object(vox.occupancy, vox.scale)], "top_k": 1, "heading_search": 1}
    work = [(None, POISON[i % len(POISON)]) for i in range(50)]
    work += [(cad, valid[cad]) for i in range(40) for cad in list(valid)[:5]]
    random.Random(0).shuffle(work)
    with httpx.Client(base_url=base, timeout=120, limits=httpx.Limits(max_connections=32)) as http:
        def send(item):
            cad, body = item
            return cad, http.post("/retrieve", json=body)

        with ThreadPoolExecutor(32) as pool:
            answers = list(pool.map(send, work))
    assert all(r.status_code < 500 for _, r in answers), [r.text for _, r in answers if r.status_code >= 500][:3]
    wrong = [(cad, r.status_code) for cad, r in answers if cad is not None and (
        r.status_code != 200 or r.json()["results"][0]["matches"][0]["cad_id"] != cad)]
    assert wrong == [] and sum(cad is not None for cad, _ in answers) == 200


def test_a_stopping_process_is_done_before_compose_kills_the_container():
    import re

    from service.settings import Settings
    from service.supervisor import stop_seconds

    compose = (REPO / "docker-compose.yml").read_text()
    grace = int(re.search(r"stop_grace_period: (\d+)s", compose).group(1))
    assert stop_seconds(Settings()) + 2.0 < grace  # the supervisor's own kill comes first


# ------------------------------------------------------------------ large bodies (F7)
def test_large_bodies_parsed_in_the_worker_process_answer_as_small_ones(make_client, cad_db, db_ids, helpers):
    """The same request, once small (parsed in the loop) and once padded with whitespace past
    PAUSE_GC_FROM_BYTES (parsed in service/body_parser.py's worker process): equal answers and
    equal errors."""
    from service.routes.retrieve import PAUSE_GC_FROM_BYTES

    client = make_client(min_points=1)  # the two-triangle mesh is enough
    vox = helpers.cad_voxels(cad_db, db_ids[2])
    points = helpers.voxel_center_points(vox.occupancy, vox.extents, np.eye(3), [0.5, 0.0, -1.0])
    box = {"center": [0.5, 0.0, -1.0], "extents": vox.extents.tolist()}
    faces = [[0, 1, 2], [2, 3, 4]]
    bodies = [
        {"objects": [{"points": points.tolist(), "box": box}], "top_k": 3},
        {"objects": [{"voxels": {"indices": np.argwhere(vox.occupancy).tolist()}, "scale": vox.scale.tolist()},
                     {"mesh": {"vertices": points[:5].tolist(), "faces": faces}, "box": box}], "top_k": 2},
        {"objects": [{"voxels": {"indices": [[10**31, 0, 0]]}, "scale": [1, 1, 1]}]},  # 422 naming the field
        {"objects": [{"points": points.tolist(), "box": {**box, "extents": [1, -1, 1]}}]},
        {"objects": [{"mesh": {"vertices": points[:5].tolist(), "faces": [[0, 1, 99]]}, "box": box}]},
    ]
    statuses = []
    for body in bodies:
        raw = json.dumps(body).encode()
        padded = raw[:-1] + b" " * PAUSE_GC_FROM_BYTES + raw[-1:]
        small, large = (client.post("/retrieve", content=b, headers={"content-type": "application/json"})
                        for b in (raw, padded))
        assert (large.status_code, large.json()) == (small.status_code, small.json()), body["objects"][0].keys()
        statuses.append(large.status_code)
    assert statuses == [200, 200, 422, 422, 422]
    bad = b'{"objects": [' + b" " * PAUSE_GC_FROM_BYTES + b"}"
    r = client.post("/retrieve", content=bad, headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["error"]["code"] == "malformed_json"
    # multipart bodies (the request part padded, an NPY file part) on /retrieve and /retrieve/scene alike
    npy = io.BytesIO()
    np.save(npy, points.astype(np.float32))
    for route, request in (("/retrieve", {"objects": [{"points": {"file": "scan"}, "box": box}], "top_k": 3}),
                           ("/retrieve/scene", {"objects": [{"points": {"file": "scan"}, "box": box}]}),
                           ("/retrieve", {"objects": [{"points": {"file": "nope"}, "box": box}]})):
        raw = json.dumps(request)
        small, large = (client.post(route, data={"request": part},
                                    files={"scan": ("scan.npy", npy.getvalue(), "application/octet-stream")})
                        for part in (raw, raw[:-1] + " " * PAUSE_GC_FROM_BYTES + raw[-1:]))
        assert (large.status_code, large.content) == (small.status_code, small.content), (route, small.text[:200])
        statuses.append(large.status_code)
    assert statuses[-3:] == [200, 200, 422]
    assert client.app.state.body_parser._pool is not None  # the worker process did parse them
