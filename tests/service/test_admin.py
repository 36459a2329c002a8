"""Admin rebuild: auth, 202/409, job progress, validation, atomic swap under live queries."""

from __future__ import annotations

import threading
import time

import httpx
import pytest

TOKEN = "s3cret-token"


def _wait_job(get, job_id, headers, timeout=120.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        job = get(f"/index/jobs/{job_id}", headers=headers).json()
        if job["status"] in ("succeeded", "failed"):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not finish")


def test_admin_disabled_without_token(client):
    response = client.post("/index/rebuild", json={})
    assert response.status_code == 403
    assert response.json()["error"]["code"] == "admin_disabled"
    assert client.get("/index/jobs/x").status_code == 403


def test_wrong_and_right_token(make_client, cad_db_b):
    client = make_client(admin_token=TOKEN, allowed_roots=[cad_db_b.parent])
    assert client.post("/index/rebuild", json={}).status_code == 401
    wrong = client.post("/index/rebuild", json={}, headers={"Authorization": "Bearer nope"})
    assert wrong.status_code == 401 and wrong.headers["www-authenticate"] == "Bearer"
    assert client.post("/index/rebuild", json={}, headers={"Authorization": TOKEN}).status_code == 401
    # a folder outside the allowed roots is refused before any work
    auth = {"Authorization": f"Bearer {TOKEN}"}
    outside = client.post("/index/rebuild", json={"cad_root": "/etc"}, headers=auth)
    assert outside.status_code == 403 and outside.json()["error"]["field"] == "cad_root"
    old = client.get("/index").json()
    right = client.post("/index/rebuild", json={"cad_root": str(cad_db_b)}, headers=auth)
    assert right.status_code == 202, right.text
    job = right.json()
    assert right.headers["location"] == f"/index/jobs/{job['id']}"
    again = client.post("/index/rebuild", json={}, headers=auth)
    assert again.status_code == 409  # one job at a time
    done = _wait_job(client.get, job["id"], auth)
    assert done["status"] == "succeeded", done
    assert done["total"] > 0 and done["done"] == done["total"]
    new = client.get("/index", headers=auth).json()  # the catalog's path: shown to the admin only
    assert new["version"] == done["version"] != old["version"]
    assert new["count"] == 40 and new["catalog"]["root"] == str(cad_db_b.resolve())
    assert client.get("/index/jobs/nothing", headers=auth).status_code == 404


def test_failed_rebuild_keeps_old_index(make_client, cad_db_b, tmp_path):
    bad = cad_db_b.parent / "not-a-checkpoint"
    bad.mkdir(exist_ok=True)
    client = make_client(admin_token=TOKEN, allowed_roots=[cad_db_b.parent])
    auth = {"Authorization": f"Bearer {TOKEN}"}
    old = client.get("/index").json()["version"]
    job = client.post("/index/rebuild", json={"checkpoint": str(bad)}, headers=auth).json()
    done = _wait_job(client.get, job["id"], auth)
    assert done["status"] == "failed" and done["error"]
    assert client.get("/index").json()["version"] == old
    assert client.get("/health/ready").status_code == 200


@pytest.fixture
def live_server(make_live_server, cad_db_b):
    return make_live_server(admin_token=TOKEN, allowed_roots=[cad_db_b.parent])


@pytest.mark.slow
def test_rebuild_during_queries_real_server(live_server, cad_db, cad_db_b, db_ids, helpers):
    """Every answer comes from exactly one index version: its ids all belong to that version."""
    from readers.shapenet import read_catalog

    ids_b = {e.cad_id for e in read_catalog(cad_db_b)}
    ids_a = set(db_ids)
    assert not (ids_a & ids_b)  # the two databases share no id, so versions are told apart
    vox = helpers.cad_voxels(cad_db, db_ids[7])
    body = {"objects": [helpers.packed_object(vox.occupancy, vox.scale)] * 2, "top_k": 10}
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=live_server, timeout=30) as http:
        old_version = http.get("/index").json()["version"]
        answers: list[tuple[str, set[str]]] = []
        errors: list[str] = []
        stop = threading.Event()

        def query_loop():
            with httpx.Client(base_url=live_server, timeout=30) as c:
                while not stop.is_set():
                    r = c.post("/retrieve", json=body)
                    if r.status_code != 200:
                        errors.append(r.text)
                        continue
                    a = r.json()
                    answers.append((a["index_version"], {m["cad_id"] for res in a["results"] for m in res["matches"]}))

        workers = [threading.Thread(target=query_loop) for _ in range(3)]
        for w in workers:
            w.start()
        time.sleep(0.3)
        job = http.post("/index/rebuild", json={"cad_root": str(cad_db_b)}, headers=auth).json()
        done = _wait_job(http.get, job["id"], auth)
        time.sleep(0.3)
        stop.set()
        for w in workers:
            w.join(30)
    assert done["status"] == "succeeded", done
    assert not errors, errors[:3]
    new_version = done["version"]
    versions = {v for v, _ in answers}
    assert versions == {old_version, new_version}
    for version, ids in answers:
        assert ids <= (ids_a if version == old_version else ids_b), version
