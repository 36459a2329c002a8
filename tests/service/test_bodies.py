"""Binary bodies of POST /retrieve over real HTTP (uvicorn): multipart file parts (PLY, NPY,
raw float32), gzip-encoded bodies, 415 for what is not read, and the body limit on the
decoded size (a real gzip bomb). Each accepted form must answer exactly what the JSON body
with the same points as base64 answers."""

from __future__ import annotations

import base64
import gzip
import io
import json
import logging
import resource
import shutil
import zlib

import httpx
import numpy as np
import pytest
import trimesh

from readers.ply import write_ply

BOX = {"center": [1.0, 0.5, 2.0], "extents": [0.9, 0.7, 0.6], "rotation": {"yaw": 0.4, "up": "z"}}
OPTIONS = {"top_k": 5, "heading_search": 1, "rerank": 20}


@pytest.fixture(scope="module")
def base(tmp_path_factory, warm_cache, cad_db, checkpoint_dir, helpers):
    """One real server for the module (default CADRET_MAX_BODY_BYTES, 32 MiB)."""
    from service.settings import Settings

    cache = tmp_path_factory.mktemp("bodies") / "cache"
    shutil.copytree(warm_cache, cache)
    settings = Settings(cad_root=cad_db, checkpoint=checkpoint_dir, cache_dir=cache, torch_threads=2, max_wait_ms=1.0)
    with helpers.running_server(settings) as url:
        yield url


@pytest.fixture(scope="module")
def http(base):
    with httpx.Client(base_url=base, timeout=60) as client:
        yield client


@pytest.fixture(scope="module")
def points(cad_db, db_ids, helpers) -> np.ndarray:
    """(N, 3) float32 world points of a CAD's voxels in BOX, on a 1/256 grid (so ASCII PLY's
    8 decimals hold them exactly)."""
    from geometry import OrientedBox

    vox = helpers.cad_voxels(cad_db, db_ids[3])
    box = OrientedBox.from_yaw(BOX["center"], BOX["extents"], 0.4, up="z")
    pts = helpers.voxel_center_points(vox.occupancy, box.extents, box.rotation, box.center)
    return (np.round(pts * 256) / 256).astype(np.float32)


def _b64(array: np.ndarray) -> dict:
    return {"base64": base64.b64encode(np.ascontiguousarray(array).tobytes()).decode()}


@pytest.fixture(scope="module")
def reference(http, points) -> dict:
    """The answer to the JSON body with the points as base64 float32."""
    r = http.post("/retrieve", json={"objects": [{"points": _b64(points.astype("<f4")), "box": BOX}], **OPTIONS})
    assert r.status_code == 200, r.text
    assert r.json()["results"][0]["matches"]
    return r.json()


def _npy(array) -> bytes:
    out = io.BytesIO()
    np.save(out, array, allow_pickle=False)
    return out.getvalue()


def _ply(tmp_path, points, faces=None) -> bytes:
    write_ply(tmp_path / "p.ply", points, faces)
    return (tmp_path / "p.ply").read_bytes()


def _multipart(http, files: dict[str, bytes], request: dict | str | None, headers=None, **parts) -> httpx.Response:
    data = {} if request is None else {"request": request if isinstance(request, str) else json.dumps(request)}
    return http.post("/retrieve", data={**data, **parts}, headers=headers,
                     files={name: (f"{name}.bin", blob, "application/octet-stream") for name, blob in files.items()})


def _points_request(part: str = "scan") -> dict:
    return {"objects": [{"points": {"file": part}, "box": BOX}], **OPTIONS}


@pytest.mark.parametrize("form", ["npy-float32", "npy-float64-big-endian", "ply-binary", "ply-ascii-trimesh", "raw-float32"])
def test_a_file_part_answers_as_the_base64_json_body(http, reference, points, tmp_path, form):
    blob = {
        "npy-float32": lambda: _npy(points),
        "npy-float64-big-endian": lambda: _npy(points.astype(">f8")),
        "ply-binary": lambda: _ply(tmp_path, points),
        "ply-ascii-trimesh": lambda: trimesh.exchange.ply.export_ply(trimesh.PointCloud(points), encoding="ascii"),
        "raw-float32": lambda: points.astype("<f4").tobytes(),
    }[form]()
    r = _multipart(http, {"scan": blob}, _points_request())
    assert r.status_code == 200, r.text
    assert r.json() == reference


def test_a_mesh_from_one_ply_part_answers_as_its_base64_json(http, tmp_path):
    rng = np.random.default_rng(4)
    local = (rng.random((400, 3)) - 0.5) * np.array(BOX["extents"]) * 0.8
    from geometry import OrientedBox

    box = OrientedBox.from_yaw(BOX["center"], BOX["extents"], 0.4, up="z")
    vertices = box.box_to_world(local).astype(np.float32)
    faces = rng.integers(0, 400, size=(300, 3))
    as_json = {"objects": [{"mesh": {"vertices": _b64(vertices), "faces": _b64(faces.astype("<i4"))}, "box": BOX}],
               **OPTIONS}
    expected = http.post("/retrieve", json=as_json)
    assert expected.status_code == 200, expected.text
    request = {"objects": [{"mesh": {"vertices": {"file": "room"}, "faces": {"file": "room"}}, "box": BOX}], **OPTIONS}
    r = _multipart(http, {"room": _ply(tmp_path, vertices, faces)}, request)
    assert r.status_code == 200, r.text
    assert r.json() == expected.json()
    # faces as an int NPY part and vertices as raw float32
    request = {"objects": [{"mesh": {"vertices": {"file": "v"}, "faces": {"file": "f"}}, "box": BOX}], **OPTIONS}
    r = _multipart(http, {"v": vertices.tobytes(), "f": _npy(faces.astype(np.int32))}, request)
    assert r.status_code == 200 and r.json() == expected.json()


def test_gzip_bodies_answer_as_the_plain_ones(http, reference, points):
    body = json.dumps({"objects": [{"points": _b64(points.astype("<f4")), "box": BOX}], **OPTIONS}).encode()
    r = http.post("/retrieve", content=gzip.compress(body),
                  headers={"content-type": "application/json", "content-encoding": "gzip"})
    assert r.status_code == 200, r.text
    assert r.json() == reference
    # a multipart body, gzipped as a whole and sent in pieces (no Content-Length)
    plain = httpx.Request("POST", "http://x/retrieve", data={"request": json.dumps(_points_request())},
                          files={"scan": ("scan.npy", _npy(points), "application/octet-stream")})
    packed = gzip.compress(plain.read())
    r = http.post("/retrieve", content=iter([packed[i:i + 4096] for i in range(0, len(packed), 4096)]),
                  headers={"content-type": plain.headers["content-type"], "content-encoding": "gzip"})
    assert r.status_code == 200, r.text
    assert r.json() == reference


def test_json_needs_no_content_type_and_takes_json_suffixes(http, reference, points):
    body = json.dumps({"objects": [{"points": _b64(points.astype("<f4")), "box": BOX}], **OPTIONS}).encode()
    for headers in ({}, {"content-type": "application/vnd.cadret+json; charset=utf-8"}):
        r = httpx.Client(base_url=str(http.base_url)).post("/retrieve", content=body, headers=headers)
        assert r.status_code == 200, (headers, r.text)
        assert r.json() == reference


def _error(r: httpx.Response, status: int, code: str, field: str | None) -> dict:
    assert r.status_code == status, r.text
    error = r.json()["error"]
    assert (error["status"], error["code"], error["field"]) == (status, code, field), error
    assert field is None or field in error["message"]
    return error


@pytest.mark.parametrize("content_type, blob", [
    ("application/octet-stream", _npy(np.zeros((10, 3), np.float32))),
    ("model/x-ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                    b"property float z\nend_header\n0 0 0\n"),
    ("text/plain", b'{"objects": []}'),
    ("application/x-www-form-urlencoded", b"objects=1"),
], ids=["npy", "ply", "text", "form"])
def test_a_body_of_another_media_type_is_415_with_the_accepted_list(http, content_type, blob):
    error = _error(http.post("/retrieve", content=blob, headers={"content-type": content_type}),
                   415, "unsupported_media_type", "content-type")
    assert content_type in error["message"]
    assert error["details"][0]["accepted"] == ["application/json", "multipart/form-data"]


def test_an_encoding_other_than_gzip_is_415(http):
    r = http.post("/retrieve", content=b"\x00\x01", headers={"content-type": "application/json", "content-encoding": "br"})
    error = _error(r, 415, "unsupported_media_type", "content-encoding")
    assert error["details"][0]["accepted"] == ["gzip"] and r.headers["accept-encoding"] == "gzip"


@pytest.mark.parametrize("blob", [b"not gzip at all", gzip.compress(b'{"objects": []}')[:-9], b""],
                         ids=["not-gzip", "truncated", "empty"])
def test_a_broken_gzip_stream_is_400(http, blob, caplog):
    with caplog.at_level(logging.WARNING, logger="cadret.service"):
        r = http.post("/retrieve", content=blob, headers={"content-type": "application/json", "content-encoding": "gzip"})
    _error(r, 400, "malformed_body", "body")
    assert not [rec for rec in caplog.records if rec.name == "cadret.service"]  # a client mistake, not a logged failure


def _truncated_ply(tmp_path, points) -> bytes:
    return _ply(tmp_path, points)[:-5]


@pytest.mark.parametrize("case, files, request_, status, code, field, words", [
    ("unknown part", {"scan": b""}, _points_request("scans"), 422, "invalid_input", "objects[0].points.file",
     "no file part named 'scans'"),
    ("truncated PLY", "truncated-ply", _points_request(), 422, "invalid_input", "objects[0].points.file",
     "not a readable PLY (part 'scan'"),
    ("NPY (N, 2)", {"scan": _npy(np.zeros((10, 2), np.float32))}, _points_request(), 422, "invalid_input",
     "objects[0].points.file", "shape (10, 2), not (N, 3)"),
    ("NPY int", {"scan": _npy(np.zeros((10, 3), np.int32))}, _points_request(), 422, "invalid_input",
     "objects[0].points.file", "dtype int32, not a float dtype"),
    ("NPY claims more", {"scan": _npy(np.zeros((1000, 3), np.float32))[:200]}, _points_request(), 422,
     "invalid_input", "objects[0].points.file", "declares shape (1000, 3) (12000 bytes of data)"),
    ("raw length", {"scan": bytes(13)}, _points_request(), 422, "invalid_input", "objects[0].points.file",
     "13 bytes are not a multiple of 12"),
    ("faces float NPY", {"v": bytes(36), "f": _npy(np.zeros((1, 3)))},
     {"objects": [{"mesh": {"vertices": {"file": "v"}, "faces": {"file": "f"}}, "box": BOX}]}, 422,
     "invalid_input", "objects[0].mesh.faces.file", "not an integer dtype"),
    ("NaN in a part", {"scan": np.array([[np.nan, 0, 0]], "<f4").tobytes()}, _points_request(), 422,
     "invalid_input", "objects[0].points.file", "NaN"),
    ("no request part", {"scan": bytes(12)}, None, 422, "invalid_input", "request", "part named 'request'"),
    ("request not JSON", {"scan": bytes(12)}, "{objects", 422, "malformed_json", "request", "not valid JSON"),
    ("bad request field", {"scan": bytes(12)}, {"objects": [{"points": {"file": ""}, "box": BOX}]}, 422,
     "invalid_request", "objects[0].points.file", "at least 1 character"),
], ids=lambda v: v if isinstance(v, str) and " " in v else None)
def test_bad_parts_are_4xx_naming_the_field(http, points, tmp_path, case, files, request_, status, code, field, words):
    if files == "truncated-ply":
        files = {"scan": _truncated_ply(tmp_path, points)}
    error = _error(_multipart(http, files, request_), status, code, field)
    assert words in error["message"], error["message"]


def test_a_part_without_a_filename_and_a_file_ref_in_json_are_422(http):
    r = _multipart(http, {"other": bytes(12)}, _points_request(), scan="0 0 0")  # scan: a form field, not a file
    assert "with a filename" in _error(r, 422, "invalid_input", "scan")["message"]
    r = http.post("/retrieve", json=_points_request())
    assert "multipart/form-data" in _error(r, 422, "invalid_input", "objects[0].points.file")["message"]


def test_a_broken_multipart_body_is_400(http):
    r = http.post("/retrieve", content=b"--x\r\nnonsense", headers={"content-type": "multipart/form-data"})
    _error(r, 400, "malformed_body", "body")


def _bomb() -> tuple[bytes, int]:
    """A real gzip bomb: 1 GiB of zeros as 1,024 gzip members of 1 MiB each (~1 MB in all; any
    gunzip expands it to the full GiB)."""
    member = gzip.compress(bytes(1 << 20), compresslevel=9)
    assert len(zlib.decompressobj(31).decompress(member)) == 1 << 20
    return member * 1024, 1024 * (1 << 20)


def test_a_gzip_bomb_is_413_without_expanding_and_the_next_request_is_served(http, reference, points):
    bomb, expanded = _bomb()
    assert len(bomb) < 1.5e6 and expanded == 1 << 30
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB; the server runs in this process
    r = http.post("/retrieve", content=bomb, headers={"content-type": "application/json", "content-encoding": "gzip"})
    error = _error(r, 413, "body_too_large", None)
    assert "decompressed" in error["message"] and "CADRET_MAX_BODY_BYTES" in error["message"]
    grown_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mib < 200, f"peak memory grew {grown_mib:.0f} MiB"  # the limit is 32 MiB; the bomb 1 GiB
    body = {"objects": [{"points": _b64(points.astype("<f4")), "box": BOX}], **OPTIONS}
    assert http.post("/retrieve", json=body).json() == reference


def test_the_limit_applies_to_multipart_and_decoded_bodies(make_settings, helpers, points):
    with helpers.running_server(make_settings(max_body_bytes=64 * 1024)) as url, httpx.Client(base_url=url) as http:
        big = np.zeros((8000, 3), np.float32)  # 96 KB of points
        r = _multipart(http, {"scan": _npy(big)}, _points_request())
        assert r.status_code == 413 and r.json()["error"]["code"] == "body_too_large", r.text
        # 96 KB of JSON compresses far below the limit; decoded it is above it
        body = json.dumps({"objects": [{"points": big.tolist(), "box": BOX}]}).encode()
        packed = gzip.compress(body)
        assert len(packed) < 64 * 1024 < len(body)
        r = http.post("/retrieve", content=packed, headers={"content-type": "application/json", "content-encoding": "gzip"})
        assert r.status_code == 413 and "decompressed" in r.json()["error"]["message"], r.text
        small = _multipart(http, {"scan": _npy(points[:2000])}, _points_request())
        assert small.status_code == 200, small.text
