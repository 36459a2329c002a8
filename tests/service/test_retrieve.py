"""POST /retrieve end to end: voxels and points + box, self retrieval, rotations, filters."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation


def _post(client, objects, **options):
    response = client.post("/retrieve", json={"objects": objects, **options})
    assert response.status_code == 200, response.text
    return response.json()


def test_own_voxels_retrieve_self_first(client, cad_db, db_ids, helpers):
    probes = db_ids[::6]
    objects = []
    for cad_id in probes:
        vox = helpers.cad_voxels(cad_db, cad_id)
        objects.append(helpers.packed_object(vox.occupancy, vox.scale))
    answer = _post(client, objects, top_k=3)
    assert answer["index_version"]
    for cad_id, result in zip(probes, answer["results"], strict=True):
        first = result["matches"][0]
        assert first["cad_id"] == cad_id
        assert first["rank"] == 1 and first["score"] == pytest.approx(1.0, abs=1e-4)
        assert [m["rank"] for m in result["matches"]] == [1, 2, 3]
        scores = [m["score"] for m in result["matches"]]
        assert scores == sorted(scores, reverse=True)


def test_voxel_encodings_agree(client, cad_db, db_ids, helpers):
    vox = helpers.cad_voxels(cad_db, db_ids[5])
    occ = vox.occupancy
    scale = [float(s) for s in vox.scale]
    packed = helpers.packed_object(occ, scale)
    dense = {"voxels": {"dense": occ.astype(int).tolist()}, "scale": scale}
    sparse = {"voxels": {"indices": np.argwhere(occ).tolist()}, "scale": scale}
    answer = _post(client, [packed, dense, sparse], top_k=5)
    ids = [[m["cad_id"] for m in r["matches"]] for r in answer["results"]]
    assert ids[0] == ids[1] == ids[2] and ids[0][0] == db_ids[5]
    # no box: the transform places the CAD in the grid's own frame (centred, extents = scale)
    t = np.array(answer["results"][0]["matches"][0]["transform"])
    corner = np.append(vox.center + vox.extents / 2, 1.0)
    assert np.allclose((t @ corner)[:3], np.asarray(vox.scale) / np.linalg.norm(vox.scale) / 2, atol=1e-5)


def _points_object(points, center, extents, rotation_matrix, kind="quaternion"):
    if kind == "quaternion":
        x, y, z, w = Rotation.from_matrix(rotation_matrix).as_quat()
        rot = {"quaternion": [w, x, y, z]}
    else:
        rot = {"matrix": np.asarray(rotation_matrix).tolist()}
    return {
        "points": np.asarray(points).tolist(),
        "box": {"center": list(map(float, center)), "extents": list(map(float, extents)), "rotation": rot},
    }


def test_points_and_box_retrieve_self_and_rotation_invariant(client, cad_db, db_ids, helpers):
    cad_id = db_ids[11]
    vox = helpers.cad_voxels(cad_db, cad_id)
    from readers.shapenet import read_metric_extents

    # a scan in metres, at the CAD's real size (a CAD scores 1 only at its own size)
    real = np.linalg.norm(read_metric_extents(cad_db / cad_id / "models" / "model_normalized.obj"))
    extents = vox.extents / np.linalg.norm(vox.extents) * real
    rng = np.random.default_rng(3)
    objects, boxes = [], []
    for i in range(4):
        rot = np.eye(3) if i == 0 else Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        center = rng.normal(size=3) * 3
        # points and box rotated (and moved) together
        pts = helpers.voxel_center_points(vox.occupancy, extents, rot, center)
        objects.append(_points_object(pts, center, extents, rot, "quaternion" if i % 2 else "matrix"))
        boxes.append((center, extents, rot))
    answer = _post(client, objects, top_k=5)
    ranked = [[(m["cad_id"], round(m["score"], 4)) for m in r["matches"]] for r in answer["results"]]
    assert ranked[0][0][0] == cad_id and ranked[0][0][1] == pytest.approx(1.0, abs=1e-4)
    for other in ranked[1:]:
        assert [c for c, _ in other] == [c for c, _ in ranked[0]]
        assert np.allclose([s for _, s in other], [s for _, s in ranked[0]], atol=2e-4)
    # the transform takes the CAD's box corners onto the query box's corners
    for (center, ext, rot), result in zip(boxes, answer["results"], strict=True):
        t = np.array(result["matches"][0]["transform"])
        cad_corner = np.append(vox.center + vox.extents * np.array([0.5, -0.5, 0.5]), 1.0)
        world = rot @ (ext * np.array([0.5, -0.5, 0.5])) + center
        assert np.allclose((t @ cad_corner)[:3], world, atol=1e-6)


def test_points_base64_and_yaw_up_z(client, cad_db, db_ids, helpers):
    import base64

    from geometry import OrientedBox

    cad_id = db_ids[20]
    vox = helpers.cad_voxels(cad_db, cad_id)
    box = OrientedBox.from_yaw([1.0, 2.0, 0.5], vox.extents, 0.7, up="z")
    pts = helpers.voxel_center_points(vox.occupancy, vox.extents, box.rotation, box.center).astype("<f4")
    obj = {
        "points": {"base64": base64.b64encode(pts.tobytes()).decode()},
        "box": {"center": [1.0, 2.0, 0.5], "extents": vox.extents.tolist(), "rotation": {"yaw": 0.7, "up": "z"}},
    }
    answer = _post(client, [obj], top_k=1)
    assert answer["results"][0]["matches"][0]["cad_id"] == cad_id


def test_category_filter_and_exclusions(client, cad_db, db_ids, helpers):
    cad_id = db_ids[0]
    synset = cad_id.split("/")[0]
    vox = helpers.cad_voxels(cad_db, cad_id)
    obj = helpers.packed_object(vox.occupancy, vox.scale)
    info = client.get("/index").json()
    name = info["categories"][synset]["name"]
    other = next(s for s in info["categories"] if s != synset)

    by_name = _post(client, [obj], top_k=50, categories=[name])["results"][0]["matches"]
    assert {m["synset"] for m in by_name} == {synset}
    assert len(by_name) == info["categories"][synset]["count"]  # fewer than top_k exist
    assert by_name[0]["cad_id"] == cad_id

    by_synset = _post(client, [obj], top_k=3, categories=[other])["results"][0]["matches"]
    assert {m["synset"] for m in by_synset} == {other}

    excluded = _post(client, [obj], top_k=5, exclude=[cad_id, "00000000/unknown"])["results"][0]["matches"]
    assert cad_id not in [m["cad_id"] for m in excluded]
    assert len(excluded) == 5

    only = [i for i in db_ids if i.startswith(synset)]
    none_left = _post(client, [obj], top_k=5, categories=[synset], exclude=only)["results"][0]["matches"]
    assert none_left == []


def test_answer_is_the_declared_schema_and_each_transform_is_its_placement(client, cad_db, db_ids, helpers):
    """The route writes its JSON by hand (no FastAPI re-validation): it must still be exactly a
    RetrieveResponse, and every batched transform must equal geometry.placement of its match."""
    from geometry import OrientedBox
    from geometry.placement import placement
    from service.schemas import RetrieveResponse

    vox = helpers.cad_voxels(cad_db, db_ids[3])
    box = OrientedBox.from_yaw([0.3, -1.0, 2.0], vox.extents * 1.7, 1.1, up="z")
    pts = helpers.voxel_center_points(vox.occupancy, vox.extents * 1.7, box.rotation, box.center)
    boxed = {"points": pts.tolist(), "box": {"center": box.center.tolist(), "extents": box.extents.tolist(),
                                             "rotation": {"yaw": 1.1, "up": "z"}}}
    objects = [helpers.packed_object(vox.occupancy, vox.scale), boxed]
    response = client.post("/retrieve", json={"objects": objects, "top_k": 4})
    assert response.status_code == 200 and response.headers["content-type"] == "application/json"
    parsed = RetrieveResponse.model_validate_json(response.content)
    assert parsed.model_dump(mode="json") == response.json()  # nothing extra, nothing missing
    index = client.app.state.holder.current.index
    own_frame = OrientedBox(np.zeros(3), np.asarray(vox.scale) / np.linalg.norm(vox.scale), np.eye(3))
    for result, scan_box in zip(parsed.results, (own_frame, box), strict=True):
        assert [m.rank for m in result.matches] == [1, 2, 3, 4]
        for m in result.matches:
            rec = index.record(m.cad_id)
            assert (m.synset, m.category) == (rec.synset, rec.category)
            assert np.allclose(m.transform, placement(rec.center, rec.extents, scan_box.turned(m.heading_turns)), atol=1e-9)
