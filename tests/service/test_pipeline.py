"""The retrieval pipeline's options: heading search, re-ranking against a naive numpy reference,
min_score, confidence, the Scan2CAD and world-axis box forms, and their 422s."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from geometry import OrientedBox


def _post(client, objects, **options):
    response = client.post("/retrieve", json={"objects": objects, **options})
    assert response.status_code == 200, response.text
    return response.json()


def _box_json(box: OrientedBox) -> dict:
    return {"center": box.center.tolist(), "extents": box.extents.tolist(),
            "rotation": {"matrix": box.rotation.tolist()}}


def _scan_of(helpers, cad_db, cad_id, box_extents_factor=1.8, yaw=0.9):
    vox = helpers.cad_voxels(cad_db, cad_id)
    box = OrientedBox.from_yaw([0.4, -1.2, 0.8], vox.extents * box_extents_factor, yaw, up="z")
    points = helpers.voxel_center_points(vox.occupancy, box.extents, box.rotation, box.center)
    return vox, box, points


@pytest.mark.parametrize("kind", ["points", "voxels"])
def test_turned_box_gives_the_same_cads_and_transforms(client, cad_db, db_ids, helpers, kind):
    """The same physical box, given with its axes turned by 90/180/270 degrees, answers the
    same: same CADs, scores, and transforms (each places the CAD facing the same way)."""
    from geometry.overlap import turn_grid

    vox, box, points = _scan_of(helpers, cad_db, db_ids[9])
    objects = []
    for k in range(4):
        turned = box.turned(k)
        if kind == "points":
            objects.append({"points": points.tolist(), "box": _box_json(turned)})
        else:
            obj = helpers.packed_object(turn_grid(vox.occupancy, k), turned.extents / np.linalg.norm(turned.extents))
            obj["box"] = _box_json(turned)
            objects.append(obj)
    results = _post(client, objects, top_k=8)["results"]
    first = results[0]["matches"]
    assert first[0]["cad_id"] == db_ids[9]
    for k, other in enumerate(results[1:], start=1):
        matches = other["matches"]
        assert [m["cad_id"] for m in matches] == [m["cad_id"] for m in first]
        assert np.allclose([m["score"] for m in matches], [m["score"] for m in first], atol=1e-5)
        for a, b in zip(matches, first, strict=True):
            assert np.allclose(a["transform"], b["transform"], atol=1e-9)
            assert (a["heading_turns"] + k) % 4 == b["heading_turns"]
    # heading_search 1 on the half-turned box ranks by its own grid alone: it finds the CAD
    # only by the grid turned back, so it cannot give the unturned box's answer
    flipped = _post(client, [objects[2]], top_k=1, heading_search=1)["results"][0]["matches"][0]
    assert flipped["heading_turns"] == 0
    assert not (flipped["cad_id"] == db_ids[9] and np.allclose(flipped["transform"], first[0]["transform"]))


def _naive_shell(solid):
    """The occupied voxels with an empty or outside 6-neighbour, by shifting the padded grid."""
    padded = np.pad(solid, 1)
    inner = np.ones_like(solid)
    for axis in range(3):
        for step in (-1, 1):
            inner &= np.roll(padded, step, axis=axis)[1:-1, 1:-1, 1:-1]
    return solid & ~inner


def _reference_rerank(client, cad_db, helpers, query_grids, query_scales, candidates, top_k, box_size=None):
    """Naive numpy: every candidate's best over the headings of
    (1 - w) overlap(query shell, CAD shell) x scale agreement x size agreement + w cosine, the
    overlap |q & c| / (|c| + e |q - c|) (e = 1: the IoU) above the floor layers of both shells,
    the size agreement exp(-ln(box diagonal / CAD's real diagonal)^2 / tau^2) with the CAD's
    real size read from its params file (1 without ``box_size``), the cosine from the served
    encoder. The reported geometry leaves the size agreement out."""
    from index.rerank import COSINE_WEIGHT, EXCESS, FLOOR_LAYERS, SCALE_TAU, SIZE_TAU
    from model.encoder import embed_numpy

    serving = client.app.state.holder.current
    emb = embed_numpy(serving.encoder, np.stack(query_grids), np.stack(query_scales).astype(np.float32))
    out = []
    for cad_id in candidates:
        cad = helpers.cad_voxels(cad_db, cad_id)
        s_c = cad.extents / np.linalg.norm(cad.extents)
        cad_emb = serving.index.embeddings[serving.index.row_of(cad_id)]
        best = (-1.0, 0.0)
        for grid, s_q, e in zip(query_grids, query_scales, emb, strict=True):
            shell, surface = _naive_shell(cad.occupancy), _naive_shell(grid)
            shell, surface = shell[:, FLOOR_LAYERS:, :], surface[:, FLOOR_LAYERS:, :]  # y is the up axis
            inter = np.logical_and(surface, shell).sum()
            overlap = inter / (shell.sum() + EXCESS * (surface.sum() - inter))
            geometry = overlap * np.exp(-np.sum((s_q - s_c) ** 2) / SCALE_TAU**2)
            size = 1.0
            if box_size is not None:
                size = np.exp(-np.log(box_size / _real_diagonal(cad_db, cad_id)) ** 2 / SIZE_TAU**2)
            score = (1 - COSINE_WEIGHT) * geometry * size + COSINE_WEIGHT * min(max(float(e @ cad_emb), 0.0), 1.0)
            best = max(best, (score, geometry))
        out.append((cad_id, *best))
    out.sort(key=lambda t: -t[1])  # stable: ties keep the cosine order of `candidates`
    return out[:top_k]


def _real_diagonal(cad_db, cad_id):
    """A CAD's real box diagonal in metres, read from its params file."""
    import json

    params = cad_db / cad_id / "models" / "model_normalized.params.json"
    return float(np.linalg.norm(json.loads(params.read_text())["metric_extents"]))


def _reference_candidates(client, cad_db, query_grids, query_scales, n, box_size=None):
    """Naive numpy: the CADs re-ranking chooses among the learned candidates, in cosine order:
    each heading's SIZE_POOL n best by cosine (n without a size), of those the n best by best-heading
    cosine - mu ln(box diagonal / CAD's real diagonal)^2."""
    from index.rerank import SIZE_POOL, SIZE_PRIOR
    from model.encoder import embed_numpy

    serving = client.app.state.holder.current
    emb = embed_numpy(serving.encoder, np.stack(query_grids), np.stack(query_scales).astype(np.float32))
    cos = emb @ serving.index.embeddings.T  # (H, C)
    pool = n * SIZE_POOL if box_size is not None else n
    rows = sorted({int(r) for h in cos for r in np.argsort(-h, kind="stable")[:pool]})
    ids = [serving.index.records[r].cad_id for r in rows]
    best = cos[:, rows].max(axis=0)
    chosen_by = best.copy()
    if box_size is not None:
        chosen_by -= SIZE_PRIOR * np.log([box_size / _real_diagonal(cad_db, c) for c in ids]) ** 2
    keep = sorted(range(len(rows)), key=lambda j: (-chosen_by[j], rows[j]))[:n]
    return [ids[j] for j in sorted(keep, key=lambda j: (-best[j], rows[j]))]


@pytest.mark.parametrize(("headings", "real_size"), [(1, True), (4, True), (4, False)])
def test_rerank_order_is_the_naive_reference(client, cad_db, db_ids, helpers, headings, real_size):
    vox, box, points = _scan_of(helpers, cad_db, db_ids[17])
    rng = np.random.default_rng(0)
    noisy = points + rng.normal(scale=0.02, size=points.shape)  # not its own grid: a real ranking
    obj = {"points": noisy.tolist(), "box": _box_json(box)}
    n = 20
    reranked = _post(client, [obj], top_k=10, rerank=n, heading_search=headings,
                     real_size=real_size)["results"][0]["matches"]

    from geometry import GridSpec, voxelize_crop
    from geometry.overlap import turn_grid, turn_scale

    grid = voxelize_crop(noisy, box, GridSpec())
    turns = {1: [0], 4: [0, 1, 2, 3]}[headings]
    grids = [turn_grid(grid.occupancy, k) for k in turns]
    scales = [turn_scale(grid.scale, k) for k in turns]
    size = float(np.linalg.norm(box.extents)) if real_size else None
    candidates = _reference_candidates(client, cad_db, grids, scales, n, size)
    if real_size:  # the size prior chose other candidates than the n best cosines
        assert candidates != _reference_candidates(client, cad_db, grids, scales, n)
    reference = _reference_rerank(client, cad_db, helpers, grids, scales, candidates, 10, size)
    assert [m["cad_id"] for m in reranked] == [c for c, _, _ in reference]
    assert np.allclose([m["score"] for m in reranked], [s for _, s, _ in reference], atol=1e-5)
    assert np.allclose([m["geometry"] for m in reranked], [g for _, _, g in reference], atol=1e-6)
    assert all(0.0 <= m["score"] <= 1.0 and -1.0 <= m["similarity"] <= 1.0 for m in reranked)


def test_min_score_and_confidence(client, cad_db, db_ids, helpers):
    vox = helpers.cad_voxels(cad_db, db_ids[4])
    own = helpers.packed_object(vox.occupancy, vox.scale)
    junk = {"voxels": {"indices": [[10, 10, 10], [11, 10, 10]]}, "scale": [0.6, 0.6, 0.5]}
    floor = np.zeros((32, 32, 32), dtype=bool)
    floor[2:30, 2:4, 2:30] = True  # a slab at the bottom of the box: floor, no object
    slab = helpers.packed_object(floor, [0.7, 0.3, 0.65])
    own_r, junk_r, slab_r = _post(client, [own, junk, slab], top_k=5)["results"]
    assert own_r["confidence"] == pytest.approx(1.0, abs=1e-4)
    assert junk_r["confidence"] < 0.05 and slab_r["confidence"] < 0.5
    assert junk_r["confidence"] < own_r["confidence"] and slab_r["confidence"] < own_r["confidence"]
    # min_score drops what scores below it, and only that
    all_matches = _post(client, [own], top_k=10)["results"][0]["matches"]
    threshold = all_matches[3]["score"]
    kept = _post(client, [own], top_k=10, min_score=threshold)["results"][0]["matches"]
    assert [m["cad_id"] for m in kept] == [m["cad_id"] for m in all_matches if m["score"] >= threshold]
    assert [m["rank"] for m in kept] == list(range(1, len(kept) + 1))
    # without re-ranking the geometry is still reported, and confidence still reads it
    plain = _post(client, [junk], top_k=3, rerank=0)["results"][0]
    assert plain["confidence"] < 0.05 and all(m["geometry"] is not None for m in plain["matches"])


def test_scan2cad_and_world_axis_boxes_equal_the_extents_form(client, cad_db, db_ids, helpers):
    from service.query import to_box
    from service.schemas import PointsObject

    rng = np.random.default_rng(5)
    q = Rotation.random(random_state=3).as_quat()  # x, y, z, w
    quat = [q[3], q[0], q[1], q[2]]
    # Scan2CAD: T R S (c + b [-1, 1]^3): a CAD box of half extents b around c, scaled and placed
    trs = {"translation": [1.0, 2.0, 0.3], "rotation": quat, "scale": [1.5, 0.8, 2.0]}
    bbox, c = [0.2, 0.4, 0.3], [0.05, -0.1, 0.0]
    obj = PointsObject.model_validate({"points": [[0, 0, 0]], "box": {"trs": trs, "bbox": bbox, "center": c}})
    got = to_box(obj.box, "objects[0].box")
    rot = Rotation.from_quat(q).as_matrix()
    corners = (np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * bbox + c)
    world = (rot @ (corners * trs["scale"]).T).T + trs["translation"]
    np.testing.assert_allclose(np.sort(got.corners(), axis=0), np.sort(world, axis=0), atol=1e-9)

    # world-axis boxes: at heading 0 the box is the axis-aligned box of `size`; heading turns it
    for up, heading in (("z", 0.0), ("z", 0.7), ("y", 0.0), ("y", -1.2)):
        center, size = rng.normal(size=3), [0.9, 0.5, 0.7]
        obj = PointsObject.model_validate(
            {"points": [[0, 0, 0]], "box": {"center": center.tolist(), "size": size, "heading": heading, "up": up}})
        box = to_box(obj.box, "objects[0].box")
        axis = 2 if up == "z" else 1
        turn = Rotation.from_rotvec(np.eye(3)[axis] * heading).as_matrix()
        aabb = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * np.array(size) / 2
        expected = aabb @ turn.T + center
        np.testing.assert_allclose(np.sort(box.corners(), axis=0), np.sort(expected, axis=0), atol=1e-9)
        world_up = np.eye(3)[axis]
        assert np.allclose(box.rotation[:, 1], world_up)  # the box's +Y is the world's up

    # over HTTP the three forms of one box answer identically
    vox, box, points = _scan_of(helpers, cad_db, db_ids[13], yaw=0.4)
    dx, dz, dy = box.extents  # z-up: box Y is world Z, box Z is world -Y
    forms = [
        _box_json(box),
        {"center": box.center.tolist(), "size": [dx, dy, dz], "heading": 0.4, "up": "z"},
        {"trs": {"translation": box.center.tolist(),
                 "rotation": np.roll(Rotation.from_matrix(box.rotation).as_quat(), 1).tolist(),
                 "scale": box.extents.tolist()}, "bbox": [0.5, 0.5, 0.5], "center": [0, 0, 0]},
    ]
    results = _post(client, [{"points": points.tolist(), "box": f} for f in forms], top_k=5)["results"]
    for other in results[1:]:
        assert [m["cad_id"] for m in other["matches"]] == [m["cad_id"] for m in results[0]["matches"]]
        for a, b in zip(other["matches"], results[0]["matches"], strict=True):
            assert np.allclose(a["transform"], b["transform"], atol=1e-9)


@pytest.mark.parametrize(
    ("options", "objects_patch", "field"),
    [
        ({"heading_search": 3}, None, "heading_search"),
        ({"heading_search": "4"}, None, "heading_search"),
        ({"box_search": 2}, None, "box_search"),
        ({"box_search": True}, None, "box_search"),
        ({"rerank": -1}, None, "rerank"),
        ({"rerank": 100000}, None, "rerank"),
        ({"min_score": 1.5}, None, "min_score"),
        ({"real_size": "yes"}, None, "real_size"),
        ({"real_size": 1}, None, "real_size"),
        ({}, {"box": {"trs": {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0], "scale": [1, -1, 1]},
                      "bbox": [0.5, 0.5, 0.5], "center": [0, 0, 0]}}, "objects[0].box.trs.scale"),
        ({}, {"box": {"trs": {"translation": [0, 0, 0], "rotation": [0, 0, 0, 0], "scale": [1, 1, 1]},
                      "bbox": [0.5, 0.5, 0.5], "center": [0, 0, 0]}}, "objects[0].box.trs.rotation"),
        ({}, {"box": {"center": [0, 0, 0], "size": [1, 0, 1], "up": "z"}}, "objects[0].box.size"),
        ({}, {"box": {"center": [0, 0, 0], "size": [1, 1, 1], "up": "x"}}, "objects[0].box"),
    ],
)
def test_bad_values_are_422_naming_the_field(client, options, objects_patch, field):
    obj = {"points": [[0.0, 0.0, 0.0]] * 30, "box": {"center": [0, 0, 0], "extents": [1, 1, 1]}}
    obj.update(objects_patch or {})
    response = client.post("/retrieve", json={"objects": [obj], **options})
    assert response.status_code == 422, response.text
    error = response.json()["error"]
    assert error["field"] is not None and error["field"].startswith(field), error


def test_too_few_points_in_the_box_is_a_422_counting_them(client):
    pts = [[0.0, 0.0, 0.0]] * 5 + [[9.0, 9.0, 9.0]] * 100
    response = client.post("/retrieve", json={"objects": [
        {"points": pts, "box": {"center": [0, 0, 0], "extents": [1, 1, 1]}}]})
    assert response.status_code == 422
    error = response.json()["error"]
    assert error["field"] == "objects[0].points" and "5 of 105 points" in error["message"]


def test_world_order_extents_with_a_z_up_yaw_get_a_warning(client):
    rng = np.random.default_rng(2)
    size = np.array([1.0, 0.3, 0.9])  # along world x, y, z (z up)
    pts = (rng.random((3000, 3)) - 0.5) * size + [2.0, 1.0, 0.45]
    right = {"center": [2.0, 1.0, 0.45], "size": size.tolist(), "heading": 0.0, "up": "z"}
    wrong = {"center": [2.0, 1.0, 0.45], "extents": size.tolist(), "rotation": {"yaw": 0.0, "up": "z"}}
    ok, bad = _post(client, [{"points": pts.tolist(), "box": b} for b in (right, wrong)], top_k=1)["results"]
    assert ok["warnings"] == []
    assert len(bad["warnings"]) == 1 and "objects[1].box" in bad["warnings"][0] and "z extent" in bad["warnings"][0]


def test_real_size_needs_a_box_in_metres_and_warns_of_one_in_other_units(client, cad_db, db_ids, helpers):
    """The same scan in centimetres: its box is 180 across, so sizes are not compared (the
    answer is real_size false's) and a warning says why; in metres no warning. A voxel grid
    sent without a box has no real size: real_size changes nothing."""
    vox, box, points = _scan_of(helpers, cad_db, db_ids[11])
    cm = {"points": (points * 100).tolist(), "box": {**_box_json(box), "center": (box.center * 100).tolist(),
                                                       "extents": (box.extents * 100).tolist()}}
    metres = {"points": points.tolist(), "box": _box_json(box)}
    on, off, plain = (_post(client, [o], top_k=6, real_size=flag)["results"][0]
                      for o, flag in ((cm, True), (cm, False), (metres, True)))
    assert [m["cad_id"] for m in on["matches"]] == [m["cad_id"] for m in off["matches"]]
    assert np.allclose([m["score"] for m in on["matches"]], [m["score"] for m in off["matches"]])
    assert len(on["warnings"]) == 1 and "objects[0].box" in on["warnings"][0] and "metres" in on["warnings"][0]
    assert off["warnings"] == [] and plain["warnings"] == []
    grid = helpers.packed_object(vox.occupancy, vox.scale)
    a, b = (_post(client, [grid], top_k=6, real_size=flag)["results"][0] for flag in (True, False))
    assert a == b and a["warnings"] == []


def test_a_mesh_body_is_sampled_like_the_training_crops(client, cad_db, db_ids, helpers):
    import base64

    import trimesh

    from geometry import GridSpec, crop_mesh_points, voxelize_points
    from synth.scans.crops import SAMPLE_DENSITY

    cad_id = db_ids[7]
    synset, model_id = cad_id.split("/")
    mesh = trimesh.load(cad_db / synset / model_id / "models" / "model_normalized.obj", force="mesh")
    box = OrientedBox.from_yaw([0.5, 0.2, -1.0], mesh.extents * 2.0, 0.6, up="z")
    # the CAD's mesh placed in the box (its bounding box onto the box), in world coordinates
    local = (mesh.vertices - mesh.bounds.mean(axis=0)) / mesh.extents * box.extents
    world = box.box_to_world(local)
    faces = np.asarray(mesh.faces)
    as_mesh = {"mesh": {"vertices": {"base64": base64.b64encode(world.astype("<f4").tobytes()).decode()},
                        "faces": faces.tolist()}, "box": _box_json(box)}
    # the scan simulator's crop of the same surface (synth/scans/crops.py), sent as voxels
    sent = trimesh.Trimesh(world.astype("<f4").astype(np.float64), faces, process=False)
    grid = voxelize_points(crop_mesh_points(sent, box, GridSpec(), density=SAMPLE_DENSITY, seed=0), box.extents)
    as_voxels = dict(helpers.packed_object(grid.occupancy, grid.scale), box=_box_json(box))
    as_points = {"points": world.tolist(), "box": _box_json(box)}
    m, v, p = _post(client, [as_mesh, as_voxels, as_points], top_k=5)["results"]
    assert [x["cad_id"] for x in m["matches"]] == [x["cad_id"] for x in v["matches"]]
    assert np.allclose([x["score"] for x in m["matches"]], [x["score"] for x in v["matches"]])
    # the vertices alone are sparser than the sampled surface: another grid, another answer
    assert [x["score"] for x in p["matches"]] != [x["score"] for x in m["matches"]]

    bad = {"mesh": {"vertices": world.tolist(), "faces": [[0, 1, len(world)]]}, "box": _box_json(box)}
    r = client.post("/retrieve", json={"objects": [bad]})
    assert r.status_code == 422 and r.json()["error"]["field"] == "objects[0].mesh.faces"


def test_confidence_goes_through_the_checkpoints_calibration(make_client, checkpoint_dir, cad_db, db_ids, helpers,
                                                             tmp_path):
    import shutil

    from readers.calibration import Calibration, write_calibration

    vox = helpers.cad_voxels(cad_db, db_ids[4])
    own = helpers.packed_object(vox.occupancy, vox.scale)  # geometry 1 with its own CAD
    calibrated = tmp_path / "ckpt-calibrated"
    shutil.copytree(checkpoint_dir, calibrated)
    write_calibration(calibrated, Calibration(geometry=[0.0, 1.0], confidence=[0.0, 0.5]))
    client = make_client(checkpoint=calibrated)
    assert _post(client, [own], top_k=1)["results"][0]["confidence"] == pytest.approx(0.5, abs=1e-4)

    damaged = tmp_path / "ckpt-damaged"
    shutil.copytree(checkpoint_dir, damaged)
    (damaged / "calibration.json").write_text("{not json")
    client = make_client(checkpoint=damaged)  # still serves; confidence = the raw geometry
    assert _post(client, [own], top_k=1)["results"][0]["confidence"] == pytest.approx(1.0, abs=1e-4)


def test_box_search_tightens_a_loose_box_and_places_the_cad_in_the_tighter_box(client, cad_db, db_ids, helpers):
    cad = db_ids[9]
    vox = helpers.cad_voxels(cad_db, cad)
    tight = OrientedBox.from_yaw([0.4, -1.2, 0.8], vox.extents, 0.9, up="z")
    points = helpers.voxel_center_points(vox.occupancy, tight.extents, tight.rotation, tight.center)
    # a box fitted to points comes out looser: here 1 / 0.94 along X
    loose = OrientedBox(tight.center, tight.extents * [1 / 0.94, 1.0, 1.0], tight.rotation)
    obj = {"points": points.tolist(), "box": _box_json(loose)}

    def own(**options):
        matches = _post(client, [obj], top_k=20, **options)["results"][0]["matches"]
        return next(m for m in matches if m["cad_id"] == cad)

    given, searched = own(box_search=1), own(box_search=4)
    assert given["box_scale"] == [1.0, 1.0, 1.0]
    assert searched["geometry"] > given["geometry"] + 0.05
    turned = loose.turned(searched["heading_turns"])
    # in the turned box's own axes, the 6% is along whichever of its X / Z is the loose one
    expected = [0.94, 1.0, 1.0] if searched["heading_turns"] % 2 == 0 else [1.0, 1.0, 0.94]
    assert searched["box_scale"] == expected
    # the transform is the CAD's unit-box placement (the same for every box) in the tighter box
    unit = np.linalg.inv(loose.turned(given["heading_turns"]).matrix()) @ np.asarray(given["transform"])
    tighter = OrientedBox(turned.center, turned.extents * np.asarray(expected), turned.rotation)
    np.testing.assert_allclose(searched["transform"], tighter.matrix() @ unit, atol=1e-9)
    # the tighter box is the object's own box again
    np.testing.assert_allclose(sorted(tighter.extents), sorted(tight.extents), rtol=1e-9)
    # without re-ranking there is nothing to search: the box as given
    learned = _post(client, [obj], top_k=5, rerank=0, box_search=4)["results"][0]["matches"]
    assert all(m["box_scale"] == [1.0, 1.0, 1.0] for m in learned)
