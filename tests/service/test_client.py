"""cadret.client against a real server (uvicorn in a thread, real HTTP, the real index):
numpy points and an OrientedBox, a bit-packed grid, errors with code and field, retries of
GETs over a dropped connection (and none of a 4xx or a POST), the async client, placement."""

from __future__ import annotations

import asyncio
import base64
import re
import socket
import threading

import httpx
import numpy as np
import pytest
import trimesh

from cadret.client import (
    AsyncCadretClient,
    CadretClient,
    CadretConnectionError,
    CadretError,
    encode_object,
    encode_request,
)
from geometry import OrientedBox

TOKEN = "client-token"


@pytest.fixture
def server(make_live_server) -> str:
    return make_live_server(admin_token=TOKEN)


def _points_query(helpers, cad_db, cad_id, box_of):
    """(points (M, 3) float32, OrientedBox) of a CAD's occupied voxel centres in a box."""
    vox = helpers.cad_voxels(cad_db, cad_id)
    box = box_of(vox.extents)
    pts = helpers.voxel_center_points(vox.occupancy, box.extents, box.rotation, box.center)
    return pts.astype(np.float32), box


def test_numpy_points_and_oriented_box(server, cad_db, db_ids, helpers):
    pts, box = _points_query(helpers, cad_db, db_ids[9],
                             lambda e: OrientedBox.from_yaw([1.0, 2.0, 3.0], e, 0.5, up="z"))
    body = encode_request([{"points": pts, "box": box}], top_k=3, heading_search=4)
    sent = body["objects"][0]
    # the fast encodings: base64 float32 points, the box's own rotation matrix
    assert np.array_equal(np.frombuffer(base64.b64decode(sent["points"]["base64"]), "<f4").reshape(-1, 3), pts)
    assert np.array_equal(np.asarray(sent["box"]["rotation"]["matrix"]), box.rotation)
    with CadretClient(server) as cadret:
        result = cadret.retrieve([{"points": pts, "box": box}], top_k=3, heading_search=4)
    best = result.results[0].matches[0]
    assert best.cad_id == db_ids[9] and best.model_id == db_ids[9].split("/")[1]
    assert best.transform.shape == (4, 4) and best.transform.dtype == np.float64
    assert len(result.results[0].matches) == 3 and result.results[0].best is best
    # the reference: the same request in the API's plain JSON form (lists, a yaw rotation)
    plain = {"objects": [{"points": pts.tolist(), "box": {"center": [1.0, 2.0, 3.0], "extents": box.extents.tolist(),
                                                           "rotation": {"yaw": 0.5, "up": "z"}}}], "top_k": 3}
    reference = httpx.post(server + "/retrieve", json=plain, timeout=30).json()
    assert result.index_version == reference["index_version"]
    for got, ref in zip(result.results[0].matches, reference["results"][0]["matches"], strict=True):
        assert (got.cad_id, got.category, got.heading_turns, got.rank) == (
            ref["cad_id"], ref["category"], ref["heading_turns"], ref["rank"])
        assert got.score == pytest.approx(ref["score"], abs=1e-6)
        np.testing.assert_allclose(got.transform, ref["transform"], atol=1e-9)


def test_bit_packed_voxel_grid(server, cad_db, db_ids, helpers):
    vox = helpers.cad_voxels(cad_db, db_ids[4])
    sent = encode_object({"voxels": vox.occupancy, "scale": vox.scale})
    # the conftest's packing (the crop files' layout) and the grid side, set from the array
    assert sent == helpers.packed_object(vox.occupancy, vox.scale)
    as_ints = encode_object({"voxels": vox.occupancy.astype(np.uint8), "scale": vox.scale})
    assert as_ints["voxels"] == sent["voxels"]
    with CadretClient(server) as cadret:
        result = cadret.retrieve([{"voxels": vox.occupancy, "scale": vox.scale}], top_k=4, rerank=0)
    assert result.results[0].matches[0].cad_id == db_ids[4]
    # the reference: the grid as occupied indices
    plain = {"objects": [{"voxels": {"indices": np.argwhere(vox.occupancy).tolist()}, "scale": vox.scale.tolist()}],
             "top_k": 4, "rerank": 0}
    reference = httpx.post(server + "/retrieve", json=plain, timeout=30).json()["results"][0]
    assert [m.cad_id for m in result.results[0].matches] == [m["cad_id"] for m in reference["matches"]]
    assert result.results[0].confidence == pytest.approx(reference["confidence"])


def test_mesh_object_from_a_trimesh(server, cad_db, db_ids):
    """A trimesh goes out as base64 float32 vertices and int32 faces and matches its CAD."""
    cad_id = db_ids[20]
    mesh = trimesh.load(cad_db / cad_id / "models" / "model_normalized.obj", force="mesh", process=False)
    lo, hi = mesh.bounds
    box = OrientedBox.from_yaw([0.5, 1.5, -1.0], (hi - lo) * 1.3, 2.0)
    scan = trimesh.Trimesh(box.box_to_world((mesh.vertices - (lo + hi) / 2) * 1.3), mesh.faces, process=False)
    sent = encode_object({"mesh": scan, "box": box})["mesh"]
    vertices = np.frombuffer(base64.b64decode(sent["vertices"]["base64"]), "<f4").reshape(-1, 3)
    faces = np.frombuffer(base64.b64decode(sent["faces"]["base64"]), "<i4").reshape(-1, 3)
    assert np.array_equal(vertices, scan.vertices.astype(np.float32)) and np.array_equal(faces, scan.faces)
    with CadretClient(server) as cadret:
        best = cadret.retrieve([{"mesh": scan, "box": box}], top_k=3).results[0].matches[0]
    assert best.cad_id == cad_id


def test_token_reaches_the_admin_view(server, cad_db, db_ids):
    with CadretClient(server, token=TOKEN) as admin, CadretClient(server) as anonymous:
        assert admin.index()["catalog"]["root"] == str(cad_db.resolve())
        assert "root" not in anonymous.index()["catalog"]
        info = anonymous.cad(db_ids[3])
        assert info["cad_id"] == db_ids[3] and info["mesh"] == f"/cads/{db_ids[3]}/mesh"


def test_errors_carry_status_code_and_field(server, cad_db, db_ids, helpers):
    pts, box = _points_query(helpers, cad_db, db_ids[2], lambda e: OrientedBox.from_yaw([0, 0, 0], e, 0.0))
    bad_box = {"center": [0, 0, 0], "extents": [0.0, 1.0, 1.0]}
    with CadretClient(server) as cadret:
        with pytest.raises(CadretError) as err:
            cadret.retrieve([{"points": pts, "box": box}, {"points": pts, "box": bad_box}])
        assert (err.value.status, err.value.code, err.value.field) == (422, "invalid_input", "objects[1].box.extents")
        assert "extents" in err.value.message and "objects[1].box.extents" in str(err.value)
        with pytest.raises(CadretError) as err:
            cadret.retrieve([{"points": pts, "box": box}], top_k=3, rerank=-1)
        assert (err.value.status, err.value.code, err.value.field) == (422, "invalid_request", "rerank")
        with pytest.raises(CadretError) as err:
            cadret.retrieve([{"points": pts, "box": box}], categories=["no-such-category"])
        assert (err.value.status, err.value.field) == (422, "categories[0]")
        with pytest.raises(CadretError) as err:
            cadret.mesh("03001627/no-such-model")
        assert (err.value.status, err.value.code, err.value.field) == (404, "not_found", "cad_id")
    # arrays the API could not mean are refused before sending, naming the field
    with pytest.raises(ValueError, match=r"objects\[0\]\.points: expected an \(N, 3\) array"):
        encode_request([{"points": pts[:, :2], "box": box}])
    with pytest.raises(ValueError, match=r"objects\[0\]\.voxels: expected an \(R, R, R\) grid"):
        encode_request([{"voxels": np.zeros((32, 32, 30), bool), "scale": [1, 1, 1]}])


class DroppingProxy:
    """A TCP proxy to a real server that closes its first ``drop`` connections after reading
    a request from them, unanswered, and forwards every later one."""

    def __init__(self, target: str, drop: int) -> None:
        host, port = target.removeprefix("http://").split(":")
        self.target = (host, int(port))
        self.drop = drop
        self.accepted = 0
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self.listener.getsockname()[1]}"
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.listener.accept()
            except OSError:
                return
            self.accepted += 1
            if self.accepted <= self.drop:
                conn.recv(65536)
                conn.close()
                continue
            upstream = socket.create_connection(self.target)
            for a, b in ((conn, upstream), (upstream, conn)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    @staticmethod
    def _pipe(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def close(self) -> None:
        self.listener.close()


def _requests_counted(server: str, method: str, route: str, status: int) -> float:
    text = httpx.get(server + "/metrics", timeout=10).text
    found = re.search(rf'cadret_http_requests_total\{{method="{method}",route="{re.escape(route)}",'
                      rf'status="{status}"\}} (\S+)', text)
    return float(found.group(1)) if found else 0.0


def test_retries_get_over_dropped_connections_only(server, cad_db, db_ids, helpers):
    proxy = DroppingProxy(server, drop=2)
    try:
        with CadretClient(proxy.url, retries=2, backoff=0.01) as cadret:
            assert cadret.index()["count"] == len(db_ids)  # dropped twice, answered the third time
        assert proxy.accepted == 3
        proxy.drop, proxy.accepted = 1, 0
        with CadretClient(proxy.url, retries=0) as cadret, pytest.raises(CadretConnectionError) as err:
            cadret.index()
        assert err.value.status is None and err.value.code == "connection_error" and proxy.accepted == 1
        # a POST that reached the server is not sent again, whatever the retries
        proxy.drop, proxy.accepted = 1, 0
        vox = helpers.cad_voxels(cad_db, db_ids[0])
        with CadretClient(proxy.url, retries=3, backoff=0.01) as cadret, pytest.raises(CadretConnectionError):
            cadret.retrieve([{"voxels": vox.occupancy, "scale": vox.scale}])
        assert proxy.accepted == 1
    finally:
        proxy.close()
    # a 4xx is an answer, never retried: the server counts one request
    route = "/cads/{synset}/{model_id}/mesh"
    before = _requests_counted(server, "GET", route, 404)
    with CadretClient(server, retries=3, backoff=0.01) as cadret, pytest.raises(CadretError):
        cadret.mesh("03001627/no-such-model")
    assert _requests_counted(server, "GET", route, 404) == before + 1
    # nothing listening: the connection is refused on every try, then the error names the URL
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        dead = f"http://127.0.0.1:{s.getsockname()[1]}"
    with CadretClient(dead, retries=1, backoff=0.01) as cadret, pytest.raises(CadretConnectionError) as err:
        cadret.retrieve([{"voxels": vox.occupancy, "scale": vox.scale}])
    assert dead in err.value.message and "2 attempts" in err.value.message
    with CadretClient(dead) as cadret, pytest.raises(CadretConnectionError):
        cadret.wait_ready(timeout=0.3, interval=0.05)


def test_async_client_matches_the_sync_client(server, cad_db, db_ids, helpers):
    queries = [[{"voxels": helpers.cad_voxels(cad_db, cad_id).occupancy,
                 "scale": helpers.cad_voxels(cad_db, cad_id).scale}] for cad_id in db_ids[:3]]

    async def run():
        async with AsyncCadretClient(server) as cadret:
            results = await asyncio.gather(*(cadret.retrieve(q, top_k=2) for q in queries))
            mesh = await results[0].results[0].matches[0].mesh()
            with pytest.raises(CadretError) as err:
                await cadret.cad("03001627/no-such-model")
            ready = await cadret.wait_ready(timeout=5)
            return results, mesh, err.value, ready

    results, mesh, error, ready = asyncio.run(run())
    assert ready["status"] == "ready" and ready["index_version"] == results[0].index_version
    with CadretClient(server) as cadret:
        expected = [cadret.retrieve(q, top_k=2) for q in queries]
        assert np.array_equal(mesh.vertices, cadret.mesh(db_ids[0]).vertices)
    assert [[m.cad_id for m in r.results[0].matches] for r in results] == \
        [[m.cad_id for m in r.results[0].matches] for r in expected]
    assert [r.results[0].matches[0].cad_id for r in results] == db_ids[:3]
    assert (error.status, error.field) == (404, "cad_id")


def test_place_puts_each_cad_on_the_query_box(server, cad_db, db_ids, helpers):
    """The placement helper puts every matched CAD's mesh bounds exactly on the query box
    (whatever quarter turn it matched at), and mesh() serves the catalog's file."""
    pts, box = _points_query(helpers, cad_db, db_ids[12],
                             lambda e: OrientedBox.from_yaw([0.4, -1.0, 2.5], e * 1.7, 1.1, up="z"))
    with CadretClient(server) as cadret:
        matches = cadret.retrieve([{"points": pts, "box": box}], top_k=5).results[0].matches
        assert len(matches) == 5
        for match in matches:
            mesh = match.mesh()
            on_disk = trimesh.load(cad_db / match.cad_id / "models" / "model_normalized.obj", force="mesh",
                                   process=False, maintain_order=True)
            assert np.array_equal(mesh.vertices, on_disk.vertices)
            placed = match.place(mesh)
            local = box.world_to_box(placed.vertices)
            np.testing.assert_allclose(local.min(axis=0), -box.extents / 2, atol=1e-9)
            np.testing.assert_allclose(local.max(axis=0), box.extents / 2, atol=1e-9)
            np.testing.assert_allclose(match.place(np.asarray(mesh.vertices)), placed.vertices, atol=1e-12)
            assert np.array_equal(mesh.vertices, on_disk.vertices)  # place() moved a copy
    assert {m.heading_turns for m in matches} <= {0, 1, 2, 3}


def test_the_readme_first_example_runs(server, capsys):
    """README.md's "A first request" runs as written against a real server (its URL swapped)."""
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    section = readme[readme.index("### A first request"):]
    start = section.index(".venv/bin/python - <<'EOF'\n") + len(".venv/bin/python - <<'EOF'\n")
    script = section[start:section.index("\nEOF\n", start)]
    assert "http://127.0.0.1:8000" in script
    exec(compile(script.replace("http://127.0.0.1:8000", server), "README.md", "exec"), {"__name__": "__main__"})
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("confidence ") and len(lines) == 1 + 5 + 1
    assert lines[-1].startswith("placed bounds [[")


@pytest.mark.slow
def test_place_real_shapenet_meshes_on_the_query_box(make_live_server, realdata):
    """Real ShapeNet v2 OBJs (groups, materials, the centroid-centred frame) served and placed:
    every match's mesh bounds land on the query box."""
    from geometry import GridSpec
    from readers.voxel_cache import voxelize_cad

    root = realdata / "shapenet-v2"
    server = make_live_server(cad_root=root)
    chair = root / "03001627" / "235c8ef29ef5fc5bafd49046c1129780" / "models" / "model_normalized.obj"
    vox = voxelize_cad(chair, GridSpec())
    box = OrientedBox.from_yaw([-2.0, 0.3, 0.5], vox.extents * 0.9, -0.7, up="z")
    with CadretClient(server) as cadret:
        matches = cadret.retrieve([{"voxels": vox.occupancy, "box": box}], top_k=6).results[0].matches
        assert matches[0].cad_id == "03001627/235c8ef29ef5fc5bafd49046c1129780" and len(matches) == 6
        for match in matches:
            local = box.world_to_box(match.place(match.mesh()).vertices)
            np.testing.assert_allclose(local.min(axis=0), -box.extents / 2, atol=1e-9)
            np.testing.assert_allclose(local.max(axis=0), box.extents / 2, atol=1e-9)
