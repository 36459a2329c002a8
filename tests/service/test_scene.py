"""POST /retrieve/scene (service/routes/scene.py): the GLB of each object's placed top CAD, read
back with trimesh; errors in the project's JSON shape."""

from __future__ import annotations

import base64
import io
import json
import struct

import numpy as np
import pytest
import trimesh

GLB = "model/gltf-binary"


def _yaw_y(yaw: float) -> np.ndarray:
    """Rotation by ``yaw`` about +Y, written out (the reference the boxes are checked against)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _cad_points_in_box(cad_db, cad_id, center, extents, rotation, n=4000, seed=0) -> np.ndarray:
    """Surface samples of a database CAD stretched into a box (its AABB onto the box)."""
    mesh = trimesh.load(cad_db / cad_id / "models" / "model_normalized.obj", force="mesh", process=False)
    lo, hi = mesh.bounds
    local = (mesh.sample(n, seed=seed) - (lo + hi) / 2) / (hi - lo) * np.asarray(extents)
    return local @ np.asarray(rotation).T + np.asarray(center)


def _gltf_json(glb: bytes) -> dict:
    """The JSON chunk of a GLB (magic, version, length, then chunk 0 = JSON)."""
    magic, version, _ = struct.unpack("<4sII", glb[:12])
    assert magic == b"glTF" and version == 2
    length, kind = struct.unpack("<I4s", glb[12:20])
    assert kind == b"JSON"
    return json.loads(glb[20:20 + length])


def _world_vertices(scene: trimesh.Scene, prefix: str) -> np.ndarray:
    """The world-frame vertices of every geometry node below the node ``prefix``."""
    parts = []
    for node in scene.graph.nodes_geometry:
        if node.startswith(prefix + "/"):
            matrix, geom = scene.graph[node]
            parts.append(trimesh.transform_points(scene.geometry[geom].vertices, matrix))
    assert parts, f"no geometry below {prefix}"
    return np.concatenate(parts)


BOXES = [  # center, extents [x, y (up), z] in the box frame, yaw about +Y
    ([1.0, 0.45, -2.0], [0.6, 0.9, 0.5], 0.0),
    ([-0.5, 0.4, 1.5], [1.2, 0.8, 0.7], 0.6),
    ([2.5, 1.0, 0.3], [0.4, 2.0, 0.9], -2.2),
]


def test_each_node_sits_in_its_query_box(client, cad_db, db_ids):
    objects, clouds = [], []
    for (center, extents, yaw), cad_id in zip(BOXES, db_ids[3::11], strict=False):
        pts = _cad_points_in_box(cad_db, cad_id, center, extents, _yaw_y(yaw))
        clouds.append(pts)
        objects.append({"points": {"base64": base64.b64encode(pts.astype("<f4").tobytes()).decode()},
                        "box": {"center": center, "extents": extents, "rotation": {"yaw": yaw}}})
    body = {"objects": objects, "top_k": 3}
    r = client.post("/retrieve/scene", json={**body, "include_points": True})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == GLB
    expected = client.post("/retrieve", json=body).json()  # the same pipeline, as JSON

    scene = trimesh.load(io.BytesIO(r.content), file_type="glb")
    for i, (center, extents, yaw) in enumerate(BOXES):
        world = _world_vertices(scene, f"object_{i}")
        local = (world - np.asarray(center)) @ _yaw_y(yaw)  # world -> box frame
        half = np.asarray(extents) / 2
        assert np.allclose(local.min(axis=0), -half, atol=1e-6), (i, local.min(axis=0), half)
        assert np.allclose(local.max(axis=0), half, atol=1e-6), (i, local.max(axis=0), half)

    nodes = {n["name"]: n for n in _gltf_json(r.content)["nodes"]}
    for i, result in enumerate(expected["results"]):
        top = result["matches"][0]
        extras = nodes[f"object_{i}"]["extras"]
        assert extras["object_index"] == i and extras["cad_id"] == top["cad_id"]
        assert extras["score"] == pytest.approx(top["score"]) and extras["category"] == top["category"]
        assert extras["confidence"] == pytest.approx(result["confidence"])
    # the three clouds differ: three point nodes, each holding exactly its object's points
    for j, pts in enumerate(clouds):
        assert nodes[f"points_{j}"]["extras"] == {"objects": [j]}
        got = np.asarray(scene.geometry[f"points_{j}"].vertices)
        assert got.shape == pts.shape and np.allclose(np.sort(got, axis=0), np.sort(pts, axis=0), atol=1e-5)


def test_points_are_left_out_by_default_and_a_shared_scan_goes_in_once(client, cad_db, db_ids):
    center, extents, yaw = BOXES[1]
    pts = _cad_points_in_box(cad_db, db_ids[8], center, extents, _yaw_y(yaw), n=1500)
    obj = {"points": pts.tolist(), "box": {"center": center, "extents": extents, "rotation": {"yaw": yaw}}}
    plain = client.post("/retrieve/scene", json={"objects": [obj, obj]})
    assert plain.status_code == 200, plain.text
    names = {n["name"] for n in _gltf_json(plain.content)["nodes"]}
    assert {"object_0", "object_1"} <= names and not any(n.startswith("points_") for n in names)
    with_points = client.post("/retrieve/scene", json={"objects": [obj, obj], "include_points": True})
    nodes = [n for n in _gltf_json(with_points.content)["nodes"] if n["name"].startswith("points_")]
    assert [n["extras"] for n in nodes] == [{"objects": [0, 1]}]


@pytest.mark.parametrize("body, field, code", [
    ({"objects": [{"points": [[0, 0, 0]], "box": {"center": [0, 0, 0], "extents": [1, 1, 1]}}],
      "include_points": "yes"}, "include_points", "invalid_request"),
    ({"objects": [{"points": [[0, 0, 0]], "box": {"center": [0, 0, 0], "extents": [1, -1, 1]}}]},
     "objects[0].box.extents", "invalid_input"),
    ({"objects": [{"points": [[0, 0, 0]], "box": {"center": [0, 0, 0], "extents": [1, 1, 1]}}],
      "top_k": 0}, "top_k", "invalid_request"),
    ({"objects": [{"voxels": {"indices": [[1, 1, 1]]}}]}, "objects[0].scale", "invalid_input"),
])
def test_bad_bodies_are_json_422s_naming_the_field(client, body, field, code):
    r = client.post("/retrieve/scene", json=body)
    assert r.status_code == 422 and r.headers["content-type"] == "application/json"
    error = r.json()["error"]
    assert error["status"] == 422 and error["code"] == code and error["field"] == field, error


def test_bodies_as_for_retrieve_and_the_route_is_documented(client):
    r = client.post("/retrieve/scene", content=b"solid x\n", headers={"content-type": "model/stl"})
    assert r.status_code == 415 and "application/json" in r.json()["error"]["details"][0]["accepted"]
    r = client.post("/retrieve/scene", content=b"solid x\n", headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["error"]["code"] == "malformed_json"
    doc = client.get("/openapi.json").json()
    op = doc["paths"]["/retrieve/scene"]["post"]
    assert op["requestBody"]["content"]["application/json"]["schema"]["$ref"].endswith("/SceneRequest")
    assert GLB in op["responses"]["200"]["content"]
    assert "include_points" in doc["components"]["schemas"]["SceneRequest"]["properties"]


def test_a_voxel_object_is_placed_in_its_grid_frame(client, cad_db, db_ids, helpers):
    vox = helpers.cad_voxels(cad_db, db_ids[5])
    r = client.post("/retrieve/scene", json={"objects": [helpers.packed_object(vox.occupancy, vox.scale)]})
    assert r.status_code == 200, r.text
    scene = trimesh.load(io.BytesIO(r.content), file_type="glb")
    half = np.asarray(vox.scale, dtype=np.float64) / np.linalg.norm(vox.scale) / 2
    world = _world_vertices(scene, "object_0")
    # no box: centred, extents = the unit-norm scale (the /retrieve transform's frame)
    assert np.allclose(world.min(axis=0), -half, atol=1e-5) and np.allclose(world.max(axis=0), half, atol=1e-5)


def test_an_object_without_a_match_keeps_its_node(client, cad_db, db_ids, helpers):
    vox = helpers.cad_voxels(cad_db, db_ids[5])
    obj = helpers.packed_object(vox.occupancy, vox.scale)
    r = client.post("/retrieve/scene", json={"objects": [obj], "min_score": 1.0, "rerank": 0,
                                             "exclude": [db_ids[5]]})
    assert r.status_code == 200, r.text
    (node,) = [n for n in _gltf_json(r.content)["nodes"] if n["name"] == "object_0"]
    assert node["extras"]["cad_id"] is None and "children" not in node
