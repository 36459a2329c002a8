"""Replicas on several hosts: two `cadret serve` instances (each its own port and cache folder, as
on two hosts) share one CADRET_INDEX_DIR and name one session; a rebuild sent to one reaches the
other through the store's CURRENT within the follow interval (docs/DEPLOY.md, "Replicas")."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

TOKEN = "replica-token"
REPO = Path(__file__).resolve().parents[2]
FOLLOW_S = 0.5


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_rebuild_through_one_replica_reaches_the_other(cad_db, cad_db_b, checkpoint_dir, warm_cache, tmp_path,
                                                       helpers):
    shared = tmp_path / "shared-index"
    shutil.copytree(warm_cache / "index", shared)  # the store both replicas mount
    procs, logs, ports = [], [], []
    http = httpx.Client(timeout=30)
    try:
        for name in ("a", "b"):
            cache = tmp_path / f"host-{name}"
            shutil.copytree(warm_cache, cache, ignore=shutil.ignore_patterns("index"))
            port = _free_port()
            env = dict(os.environ, CADRET_CAD_ROOT=str(cad_db), CADRET_CHECKPOINT=str(checkpoint_dir),
                       CADRET_CACHE_DIR=str(cache), CADRET_INDEX_DIR=str(shared), CADRET_PROCESSES="1",
                       CADRET_SERVE_SESSION="replicas-test", CADRET_FOLLOW_INTERVAL_S=str(FOLLOW_S),
                       CADRET_ADMIN_TOKEN=TOKEN, CADRET_ALLOWED_ROOTS=str(cad_db_b.parent),
                       CADRET_TORCH_THREADS="1", CADRET_INDEX_TYPE="flat")
            env.pop("PROMETHEUS_MULTIPROC_DIR", None)
            log = open(tmp_path / f"{name}.log", "w")
            procs.append(subprocess.Popen([sys.executable, "-m", "cadret", "serve", "--port", str(port)],
                                          cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT))
            logs.append(log)
            ports.append(port)
        a, b = (f"http://127.0.0.1:{p}" for p in ports)

        def ready(url):
            try:
                return http.get(url + "/health/ready", timeout=2).status_code == 200
            except httpx.HTTPError:
                return False

        for url in (a, b):
            helpers.wait_until(lambda url=url: ready(url), 180, f"{url} ready")
        first = http.get(a + "/index").json()["version"]
        assert http.get(b + "/index").json()["version"] == first  # one store, one version

        auth = {"Authorization": f"Bearer {TOKEN}"}
        job = http.post(a + "/index/rebuild", json={"cad_root": str(cad_db_b)}, headers=auth)
        assert job.status_code == 202, job.text

        def finished():
            j = http.get(f"{a}/index/jobs/{job.json()['id']}", headers=auth).json()
            return j if j["status"] in ("succeeded", "failed") else None

        done = helpers.wait_until(finished, 180, "the rebuild")
        assert done["status"] == "succeeded", done
        moved = time.monotonic()
        assert (shared / "CURRENT").read_text().strip() == done["version"]
        helpers.wait_until(lambda: http.get(b + "/index").json()["version"] == done["version"], 60, "b to follow")
        followed = time.monotonic() - moved
        info = http.get(b + "/index").json()
        assert info["count"] == 40 and info["version"] != first
        # one follow tick, then loading the mapped version (nothing re-embedded): seconds, not a build
        assert followed < FOLLOW_S + 20, followed
    finally:
        http.close()
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
        for log in logs:
            log.close()
