"""Index versions as aliases over real HTTP (uvicorn): list, pin, roll back while queries are
in flight (every answer from one version), snapshots between two servers, damaged and foreign
uploads refused with nothing adopted."""

from __future__ import annotations

import io
import logging
import tarfile
import threading
import time

import httpx
import pytest

TOKEN = "s3cret-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def _wait_job(http, job_id, timeout=120.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        job = http.get(f"/index/jobs/{job_id}", headers=AUTH).json()
        if job["status"] in ("succeeded", "failed"):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not finish")


def _rebuild(http, cad_root) -> str:
    job = http.post("/index/rebuild", json={"cad_root": str(cad_root)}, headers=AUTH)
    assert job.status_code == 202, job.text
    done = _wait_job(http, job.json()["id"])
    assert done["status"] == "succeeded", done
    return done["version"]


@pytest.mark.slow
def test_versions_pin_and_rollback_under_queries(make_live_server, cad_db, cad_db_b, db_ids, helpers):
    from readers.shapenet import read_catalog

    base = make_live_server(admin_token=TOKEN, allowed_roots=[cad_db_b.parent])
    ids_a, ids_b = set(db_ids), {e.cad_id for e in read_catalog(cad_db_b)}
    vox = helpers.cad_voxels(cad_db, db_ids[5])
    body = {"objects": [helpers.packed_object(vox.occupancy, vox.scale)] * 2, "top_k": 8}
    with httpx.Client(base_url=base, timeout=30) as http:
        assert http.get("/index/versions").status_code == 401
        first = http.get("/index", headers=AUTH).json()
        a = first["version"]
        b = _rebuild(http, cad_db_b)
        listed = http.get("/index/versions", headers=AUTH).json()
        assert listed["count"] == 2 and listed["live"] == b and listed["keep"] == 3
        by = {v["version"]: v for v in listed["versions"]}
        assert [v["version"] for v in listed["versions"]] == [a, b]  # oldest first
        assert by[a]["count"] == 48 and by[b]["count"] == 40
        assert by[a]["catalog_hash"] == first["catalog"]["content_hash"] != by[b]["catalog_hash"]
        assert by[a]["checkpoint_hash"] == by[b]["checkpoint_hash"] == first["checkpoint"]["content_hash"]
        assert by[b]["live"] and by[b]["served"] and not by[a]["live"] and not by[a]["pinned"]
        assert by[a]["created"] <= by[b]["created"]

        pinned = http.post(f"/index/versions/{a}/pin", headers=AUTH)
        assert pinned.status_code == 200 and pinned.json()["pinned"]
        assert http.get(f"/index/versions/{a}", headers=AUTH).json()["pinned"]
        missing = http.post("/index/versions/20990101T000000000000Z-00000000/pin", headers=AUTH)
        assert missing.status_code == 404 and missing.json()["error"]["field"] == "version"

        # bad rollback requests: 4xx naming the field, the live version untouched
        bad = http.post("/index/rollback", json={}, headers=AUTH)
        assert bad.status_code == 422 and bad.json()["error"]["field"] == "version"
        gone = http.post("/index/rollback", json={"version": "nope"}, headers=AUTH)
        assert gone.status_code == 404 and gone.json()["error"]["field"] == "version"
        assert http.post("/index/rollback", json={"version": a}).status_code == 401

        answers: list[tuple[str, set[str]]] = []
        errors: list[str] = []
        stop = threading.Event()

        def query_loop():
            with httpx.Client(base_url=base, timeout=30) as c:
                while not stop.is_set():
                    r = c.post("/retrieve", json=body)
                    if r.status_code != 200:
                        errors.append(r.text)
                        continue
                    got = r.json()
                    answers.append((got["index_version"],
                                    {m["cad_id"] for res in got["results"] for m in res["matches"]}))

        workers = [threading.Thread(target=query_loop) for _ in range(3)]
        for w in workers:
            w.start()
        time.sleep(0.3)
        rolled = http.post("/index/rollback", json={"version": a}, headers=AUTH)
        time.sleep(0.3)
        stop.set()
        for w in workers:
            w.join(30)
        assert rolled.status_code == 200, rolled.text
        assert rolled.json() == {"version": a, "previous": b, "changed": True}
        assert not errors, errors[:3]
        assert {v for v, _ in answers} == {a, b}  # queries ran on both sides of the swap
        for version, ids in answers:
            assert ids <= (ids_a if version == a else ids_b), version  # never a mix
        assert http.get("/index").json()["version"] == a
        after = http.get("/index/versions", headers=AUTH).json()
        assert after["live"] == a and [v["version"] for v in after["versions"] if v["live"]] == [a]
        again = http.post("/index/rollback", json={"version": a}, headers=AUTH).json()
        assert again["changed"] is False

        unpinned = http.delete(f"/index/versions/{a}/pin", headers=AUTH)
        assert unpinned.status_code == 200 and not unpinned.json()["pinned"]
        text = http.get("/metrics").text
        assert "cadret_index_rollbacks_total 1.0" in text
        assert 'cadret_admin_jobs{state="succeeded"} 1.0' in text
        assert 'cadret_admin_jobs{state="running"} 0.0' in text


def _tamper(data: bytes, member: str) -> bytes:
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        info = tar.getmember(member)
    out = bytearray(data)
    out[info.offset_data + info.size // 3] ^= 0x55
    return bytes(out)


def test_snapshot_between_two_servers_and_refused_uploads(make_live_server, tmp_path, cad_db,
                                                          db_ids, helpers, caplog):
    one = make_live_server(admin_token=TOKEN)
    # a second service with its own, separately built store
    two = make_live_server(admin_token=TOKEN, index_dir_override=tmp_path / "other-index")
    vox = helpers.cad_voxels(cad_db, db_ids[11])
    query = {"objects": [helpers.packed_object(vox.occupancy, vox.scale)], "top_k": 5}
    with httpx.Client(base_url=one, timeout=30) as h1, httpx.Client(base_url=two, timeout=30) as h2:
        version = h1.get("/index").json()["version"]
        own = h2.get("/index").json()["version"]
        assert own != version
        assert h1.get(f"/index/versions/{version}/snapshot").status_code == 401
        snap = h1.get(f"/index/versions/{version}/snapshot", headers=AUTH)
        assert snap.status_code == 200 and snap.headers["content-type"] == "application/x-tar"
        assert int(snap.headers["content-length"]) == len(snap.content)
        assert f"cadret-index-{version}.tar" in snap.headers["content-disposition"]
        data = snap.content
        assert h1.get("/index/versions/nope/snapshot", headers=AUTH).status_code == 404

        # refused uploads: named problem, nothing adopted, the request id in the log
        count = h2.get("/index/versions", headers=AUTH).json()["count"]
        caplog.set_level(logging.WARNING, logger="cadret.service")
        cases = [
            (_tamper(data, "embeddings.npy"), "snapshot_damaged", "embeddings.npy"),
            (_tamper(data, "manifest.json"), "snapshot_damaged", "manifest.json"),
            (data[: len(data) // 2], "snapshot_damaged", None),
            (b"\x89PNG\r\n\x1a\n" + bytes(2000), "snapshot_foreign", None),
        ]
        for i, (blob, code, member) in enumerate(cases):
            r = h2.post("/index/snapshots", content=blob, headers={**AUTH, "X-Request-ID": f"upload-{i}"})
            assert r.status_code == 422, r.text
            err = r.json()["error"]
            assert err["code"] == code and err["field"] == "body"
            assert err["details"][0]["member"] == member
            if member:
                assert member in err["message"]
            assert r.headers["x-request-id"] == f"upload-{i}"
            assert any(f"upload-{i}" in rec.getMessage() for rec in caplog.records), code
        empty = h2.post("/index/snapshots", content=b"", headers=AUTH)
        assert empty.status_code == 422 and empty.json()["error"]["field"] == "body"
        assert h2.post("/index/snapshots", content=data).status_code == 401
        assert h2.get("/index/versions", headers=AUTH).json()["count"] == count

        # the archive itself: adopted (not live), then rolled to, answering as server one does
        up = h2.post("/index/snapshots", content=data, headers={**AUTH, "Content-Type": "application/x-tar"})
        assert up.status_code == 201, up.text
        assert up.json()["added"] and up.json()["version"]["version"] == version
        assert not up.json()["version"]["live"] and up.headers["location"] == f"/index/versions/{version}"
        assert h2.get("/index").json()["version"] == own
        same = h2.post("/index/snapshots", content=data, headers=AUTH)
        assert same.status_code == 200 and same.json()["added"] is False
        assert h2.post("/index/rollback", json={"version": version}, headers=AUTH).status_code == 200
        a1 = h1.post("/retrieve", json=query).json()
        a2 = h2.post("/retrieve", json=query).json()
        assert a2["index_version"] == a1["index_version"] == version
        assert [m["cad_id"] for m in a2["results"][0]["matches"]] == [m["cad_id"] for m in a1["results"][0]["matches"]]
        assert [m["score"] for m in a2["results"][0]["matches"]] == [m["score"] for m in a1["results"][0]["matches"]]
        text = h2.get("/metrics").text
        assert 'cadret_snapshot_imports_total{result="refused"} 4.0' in text
        assert 'cadret_snapshot_imports_total{result="added"} 1.0' in text


def test_snapshot_upload_over_its_limit_is_413(make_live_server):
    base = make_live_server(admin_token=TOKEN, max_snapshot_bytes=4096)
    with httpx.Client(base_url=base, timeout=30) as http:
        r = http.post("/index/snapshots", content=b"\0" * 10_000, headers=AUTH)
        assert r.status_code == 413 and "CADRET_MAX_SNAPSHOT_BYTES" in r.json()["error"]["message"]
        # every other body keeps CADRET_MAX_BODY_BYTES: a 10 kB /retrieve body is parsed
        assert http.post("/retrieve", content=b"{" + b" " * 10_000, headers={"Content-Type": "application/json"}
                         ).json()["error"]["code"] == "malformed_json"


def test_a_damaged_stored_version_is_refused_not_served(make_live_server, make_settings):
    import shutil

    from index.store import IndexStore

    base = make_live_server(admin_token=TOKEN)
    store = IndexStore(make_settings().index_dir)
    with httpx.Client(base_url=base, timeout=30) as http:
        live = http.get("/index").json()["version"]
        damaged = "29990101T000000000000Z-damaged0"
        shutil.copytree(store.versions_dir / live, store.versions_dir / damaged)
        path = store.versions_dir / damaged / "embeddings.npy"
        data = bytearray(path.read_bytes())
        data[-7] ^= 0x10
        path.write_bytes(bytes(data))
        listed = {v["version"]: v for v in http.get("/index/versions", headers=AUTH).json()["versions"]}
        assert listed[damaged]["count"] == listed[live]["count"]  # its manifest still reads
        snap = http.get(f"/index/versions/{damaged}/snapshot", headers=AUTH)
        assert snap.status_code == 409 and "embeddings.npy" in snap.json()["error"]["message"]
        rolled = http.post("/index/rollback", json={"version": damaged}, headers=AUTH)
        assert rolled.status_code == 409, rolled.text
        assert rolled.json()["error"]["code"] == "version_unusable" and rolled.json()["error"]["field"] == "version"
        assert http.get("/index").json()["version"] == live and store.current_version() == live
        assert http.get("/health/ready").status_code == 200


def test_a_snapshot_of_another_checkpoint_is_refused_as_foreign(make_live_server, tmp_path):
    import numpy as np

    from index.faiss_index import CadIndex, CadRecord
    from index.store import IndexStore

    # a well-formed snapshot, embedded with a checkpoint this service does not have
    other = IndexStore(tmp_path / "elsewhere")
    rng = np.random.default_rng(3)
    recs = [CadRecord(f"s/x{i}", "s", f"x{i}", "chair", f"s/x{i}/m.obj", (0, 0, 0), (1, 1, 1)) for i in range(6)]
    version = other.save(CadIndex(rng.normal(size=(6, 128)).astype(np.float32), recs, "flat",
                                  grids=rng.integers(0, 256, size=(6, 32**3 // 8), dtype=np.uint8)),
                         checkpoint_hash="f" * 64, checkpoint_trained=True, catalog_hash="c" * 64,
                         catalog_root="/elsewhere", resolution=32, padding=2,
                         checkpoint_path="/elsewhere/ckpt").manifest.version
    size, chunks = other.snapshot(version)
    base = make_live_server(admin_token=TOKEN)
    with httpx.Client(base_url=base, timeout=30) as http:
        before = http.get("/index/versions", headers=AUTH).json()["count"]
        r = http.post("/index/snapshots", content=b"".join(chunks), headers=AUTH)
        assert r.status_code == 422, r.text
        err = r.json()["error"]
        assert err["code"] == "snapshot_foreign" and "checkpoint" in err["message"]
        listed = http.get("/index/versions", headers=AUTH).json()
        assert listed["count"] == before and version not in {v["version"] for v in listed["versions"]}
