"""Several server processes as one session: shared startup, rebuilds that reach every
process, job state and the one-job rule across processes (service/session.py).

The in-process tests run two or more apps on one cache folder with one session id: they
share nothing but files, exactly as `cadret serve --processes N` does. The last test runs
`cadret serve --processes 2` itself.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

TOKEN = "s3cret-token"
REPO = Path(__file__).resolve().parents[2]


def _auth():
    return {"Authorization": f"Bearer {TOKEN}"}


def _wait(predicate, timeout=60.0, what="condition"):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _object(helpers, db, cad_id):
    vox = helpers.cad_voxels(db, cad_id)
    return helpers.packed_object(vox.occupancy, vox.scale)


def _wait_job(client, job_id):
    def done():
        job = client.get(f"/index/jobs/{job_id}", headers=_auth()).json()
        return job if job["status"] in ("succeeded", "failed") else None

    return _wait(done, 120, f"job {job_id}")


@pytest.fixture
def session_kw(cad_db_b):
    return dict(serve_session="session-1", follow_interval_s=0.05, admin_token=TOKEN,
                allowed_roots=[cad_db_b.parent])


def test_rebuild_in_one_process_reaches_the_others(make_client, session_kw, cad_db_b, helpers, make_settings):
    from readers.shapenet import read_catalog

    a = make_client(**session_kw)
    b = make_client(**session_kw)
    first = a.get("/index").json()
    # b joined a session that had set up the store: it adopted CURRENT, built nothing
    assert b.get("/index").json()["version"] == first["version"]
    assert b.app.state.startup.built is False
    assert (make_settings().index_dir / "SESSION").read_text().strip() == "session-1"

    job = a.post("/index/rebuild", json={"cad_root": str(cad_db_b)}, headers=_auth())
    assert job.status_code == 202
    done = _wait_job(b, job.json()["id"])  # b answers for a's job: the state file is shared
    assert done["status"] == "succeeded", done
    new = done["version"]

    _wait(lambda: b.get("/index").json()["version"] == new, 30, "b to follow the rebuild")
    assert b.get("/index").json()["count"] == 40
    assert b.app.state.follower.follows == 1
    # a swapped by its own job; its follower must not swap anything (in particular not back)
    time.sleep(0.3)
    assert a.get("/index").json()["version"] == new and a.app.state.follower.follows == 0
    # b's answers now come from the new database
    ids_b = {e.cad_id for e in read_catalog(cad_db_b)}
    cad = sorted(ids_b)[0]
    answer = b.post("/retrieve", json={"objects": [_object(helpers, cad_db_b, cad)], "top_k": 3}).json()
    assert answer["index_version"] == new
    assert {m["cad_id"] for m in answer["results"][0]["matches"]} <= ids_b

    # a process restarted into the session adopts the rebuilt index ...
    c = make_client(**session_kw)
    assert c.get("/index").json()["version"] == new and c.app.state.startup.built is False
    # ... a new session goes back to the configured database
    d = make_client(**dict(session_kw, serve_session="session-2"))
    assert d.get("/index").json()["count"] == 48


def test_job_of_another_process_gives_409(make_client, session_kw, make_settings):
    from service.rebuild import JobFiles

    a = make_client(**session_kw)
    other = JobFiles(make_settings().jobs_dir)
    lock = other.try_lock()  # what the process running a job holds
    assert lock is not None
    other.set_running("f" * 32)
    try:
        refused = a.post("/index/rebuild", json={"index_type": "hnsw"}, headers=_auth())
        assert refused.status_code == 409
        assert "f" * 32 in refused.json()["error"]["message"]
    finally:
        lock.close()
        other.set_running(None)
    started = a.post("/index/rebuild", json={"index_type": "hnsw"}, headers=_auth())
    assert started.status_code == 202
    assert _wait_job(a, started.json()["id"])["status"] == "succeeded"


def test_rollback_in_one_process_reaches_the_others(make_client, session_kw, make_settings):
    from service.rebuild import JobFiles

    a = make_client(**session_kw)
    b = make_client(**session_kw)
    first = a.get("/index").json()["version"]
    job = a.post("/index/rebuild", json={"index_type": "hnsw"}, headers=_auth())  # embeddings cached
    second = _wait_job(a, job.json()["id"])["version"]
    _wait(lambda: b.get("/index").json()["version"] == second, 30, "b to follow the rebuild")

    # a rebuild running in another process: no rollback meanwhile
    other = JobFiles(make_settings().jobs_dir)
    lock = other.try_lock()
    try:
        busy = b.post("/index/rollback", json={"version": first}, headers=_auth())
        assert busy.status_code == 409 and busy.json()["error"]["code"] == "rebuild_running"
    finally:
        lock.close()
    assert a.get("/index").json()["version"] == second

    rolled = b.post("/index/rollback", json={"version": first}, headers=_auth())
    assert rolled.status_code == 200 and rolled.json()["previous"] == second
    assert b.get("/index").json()["version"] == first  # b swapped before CURRENT moved
    _wait(lambda: a.get("/index").json()["version"] == first, 30, "a to follow the rollback")
    assert a.get("/index").json()["index_type"] == "flat"
    listed = a.get("/index/versions", headers=_auth()).json()
    assert listed["live"] == first and {v["version"] for v in listed["versions"]} == {first, second}
    # a process restarted into the session adopts the rolled-back version
    c = make_client(**session_kw)
    assert c.get("/index").json()["version"] == first


def test_job_whose_process_died_reads_failed(make_client, session_kw, make_settings):
    a = make_client(**session_kw)
    jobs = make_settings().jobs_dir
    jobs.mkdir(parents=True, exist_ok=True)
    job_id = "a" * 32
    state = {"id": job_id, "status": "running", "stage": "embed", "done": 3, "total": 40, "error": None,
             "version": None, "created": "2026-12-13T00:00:00.000Z", "finished": None,
             "cad_root": "/x", "checkpoint": "/y", "index_type": "flat", "pid": 999999}
    (jobs / f"{job_id}.json").write_text(json.dumps(state))
    got = a.get(f"/index/jobs/{job_id}", headers=_auth())
    assert got.status_code == 200
    body = got.json()
    assert body["status"] == "failed" and "pid 999999" in body["error"] and "exited" in body["error"]
    # ids are never used as paths unless they look like ids
    assert a.get("/index/jobs/..%2F..%2Fx", headers=_auth()).status_code == 404
    assert a.get("/index/jobs/" + "b" * 32, headers=_auth()).status_code == 404


def test_follower_never_loads_a_damaged_version(make_client, session_kw, make_settings):
    from index.store import IndexStore

    a = make_client(**session_kw)
    live = a.get("/index").json()["version"]
    store = IndexStore(make_settings().index_dir)
    damaged = "29990101T000000000000Z-damaged0"
    shutil.copytree(store.versions_dir / live, store.versions_dir / damaged)
    path = store.versions_dir / damaged / "index.faiss"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    store.set_current(damaged)
    follower = a.app.state.follower
    _wait(lambda: damaged in follower.failed, 10, "the follower to try the damaged version")
    assert a.get("/index").json()["version"] == live and follower.follows == 0
    assert a.post("/retrieve", json={"objects": [], "top_k": 1}).status_code == 422  # still serving
    assert a.get("/health/ready").status_code == 200


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _index_info(metrics_text: str) -> dict[str, str]:
    """Returns pid -> version of the cadret_index_info series at value 1."""
    out = {}
    for line in metrics_text.splitlines():
        if line.startswith("cadret_index_info{") and line.rstrip().endswith(" 1.0"):
            labels = dict(re.findall(r'(\w+)="([^"]*)"', line))
            out[labels["pid"]] = labels["version"]
    return out


@pytest.mark.slow
def test_cadret_serve_with_two_processes(cad_db, cad_db_b, checkpoint_dir, cache_dir, helpers, db_ids, tmp_path):
    """`cadret serve --processes 2`: two pids answer on one port, /metrics adds up both, and a
    rebuild sent to whichever process reaches both."""
    port = _free_port()
    env = dict(os.environ, CADRET_CAD_ROOT=str(cad_db), CADRET_CHECKPOINT=str(checkpoint_dir),
               CADRET_CACHE_DIR=str(cache_dir), CADRET_ADMIN_TOKEN=TOKEN,
               CADRET_ALLOWED_ROOTS=str(cad_db_b.parent), CADRET_FOLLOW_INTERVAL_S="0.2",
               CADRET_TORCH_THREADS="1", CADRET_LOG_LEVEL="info")
    env.pop("PROMETHEUS_MULTIPROC_DIR", None)
    env.pop("CADRET_ACCESS_LOG", None)
    log = open(tmp_path / "serve.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "cadret", "serve", "--processes", "2", "--port", str(port)],
                            cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    # one client, no keep-alive: each request opens its own connection (so the kernel picks the
    # process), without the ~50 ms of CPU a bare `httpx.get` spends building a client and its
    # TLS context, which would be taken from the starting servers
    http = httpx.Client(timeout=30, limits=httpx.Limits(max_keepalive_connections=0))
    try:
        def ready_pids():
            pids = set()
            for _ in range(40):  # a new connection each time: the kernel picks the process
                try:
                    r = http.get(base + "/health/ready", timeout=2)
                except httpx.HTTPError:
                    return None
                if r.status_code != 200:
                    return None
                pids.add(r.json()["pid"])
            return pids if len(pids) == 2 else None

        pids = _wait(ready_pids, 120, "two ready processes")
        assert proc.pid not in pids  # the parent supervises, the workers serve

        cad = db_ids[3]
        body = {"objects": [_object(helpers, cad_db, cad)], "top_k": 3}
        for _ in range(20):
            answer = http.post(base + "/retrieve", json=body, timeout=30)
            assert answer.status_code == 200
            assert answer.json()["results"][0]["matches"][0]["cad_id"] == cad
        text = http.get(base + "/metrics").text
        served = sum(float(ln.split()[-1]) for ln in text.splitlines()
                     if ln.startswith("cadret_http_requests_total{") and 'route="/retrieve"' in ln)
        assert served == 20  # counted in two processes, added up by whichever answered
        before = _index_info(text)
        assert set(before) == {str(p) for p in pids} and len(set(before.values())) == 1

        job = http.post(base + "/index/rebuild", json={"cad_root": str(cad_db_b)}, headers=_auth())
        assert job.status_code == 202
        job_id = job.json()["id"]

        def finished():
            j = http.get(f"{base}/index/jobs/{job_id}", headers=_auth()).json()  # any process
            return j if j["status"] in ("succeeded", "failed") else None

        done = _wait(finished, 120, "the rebuild")
        assert done["status"] == "succeeded", done
        _wait(lambda: set(_index_info(http.get(base + "/metrics").text).values()) == {done["version"]},
              30, "both processes on the new version")
        assert set(_index_info(http.get(base + "/metrics").text)) == {str(p) for p in pids}

        # a server process that dies is started again, and serves the rebuilt index
        killed = sorted(pids)[0]
        os.kill(killed, signal.SIGKILL)

        def replaced():
            try:
                info = _index_info(http.get(base + "/metrics", timeout=5).text)
            except httpx.HTTPError:  # a connection queued on the killed process's socket
                return None
            return info if len(info) == 2 and str(killed) not in info else None

        info = _wait(replaced, 120, "a new server process")
        assert set(info.values()) == {done["version"]}  # adopted the session's CURRENT, not db-a
        assert proc.poll() is None  # the supervisor is still up

        # a rollback sent to whichever process reaches every process
        rolled = http.post(base + "/index/rollback", json={"version": next(iter(before.values()))},
                           headers=_auth())
        assert rolled.status_code == 200, rolled.text
        old = rolled.json()["version"]
        _wait(lambda: set(_index_info(http.get(base + "/metrics").text).values()) == {old},
              30, "both processes back on the first version")
        # the standard collectors, one series per live server process; queue and compute time
        text = http.get(base + "/metrics").text
        live_pids = set(info)
        rss = {dict(re.findall(r'(\w+)="([^"]*)"', ln))["pid"]: float(ln.split()[-1])
               for ln in text.splitlines() if ln.startswith("process_resident_memory_bytes{")}
        assert live_pids <= set(rss) and all(v > 10e6 for v in rss.values())
        assert "python_info{" in text and "python_gc_collections_total{" in text
        waits = sum(float(ln.split()[-1]) for ln in text.splitlines()
                    if ln.startswith("cadret_encoder_queue_wait_seconds_count"))
        assert waits == 20  # the 20 retrieves; a dead process's counts stay in the sums
        assert 'cadret_admin_jobs{state="succeeded"} 1.0' in text
    finally:
        http.close()
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
    text = (tmp_path / "serve.log").read_text()
    assert proc.returncode == 0, text[-3000:]
    assert "Application startup complete" in text  # info lines are logged ...
    assert "POST /retrieve" not in text  # ... but no access log by default (CADRET_ACCESS_LOG)


def test_server_processes_log_access_only_when_asked():
    from service.settings import Settings
    from service.supervisor import server_config

    assert server_config("app", Settings(access_log=False)).access_log is False
    assert server_config("app", Settings(access_log=True)).access_log is True


def test_serve_refuses_a_port_in_use(tmp_path):
    """A second `cadret serve` on a taken port fails clearly instead of sharing its traffic."""
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen(1)
        port = held.getsockname()[1]
        env = dict(os.environ, CADRET_CACHE_DIR=str(tmp_path / "cache"))
        out = subprocess.run([sys.executable, "-m", "cadret", "serve", "--processes", "2", "--port", str(port)],
                             cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert f"CADRET_PORT / --port {port}" in out.stderr and "in use" in out.stderr


def test_a_process_that_cannot_adopt_a_damaged_index_starts_as_configured(make_client, session_kw, make_settings):
    from index.store import IndexStore

    a = make_client(**session_kw)
    live = a.get("/index").json()["version"]
    store = IndexStore(make_settings().index_dir)
    path = store.versions_dir / live / "embeddings.npy"
    path.write_bytes(path.read_bytes()[:-16])  # damaged on disk after a loaded it
    b = make_client(**session_kw)  # restarted into the session: adopting fails, it rebuilds
    info = b.get("/index").json()
    assert b.get("/health/ready").status_code == 200
    assert info["version"] != live and info["count"] == 48
    assert b.app.state.startup.built is True
