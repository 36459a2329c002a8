"""cadret.client's retrieve_scene and mesh(format="glb") against a real server."""

from __future__ import annotations

import io

import numpy as np
import trimesh

from cadret.client import CadretClient
from geometry import OrientedBox


def test_retrieve_scene_places_each_top_cad_on_its_box(make_live_server, cad_db, db_ids, helpers):
    server = make_live_server()
    objects, boxes = [], []
    for i, cad_id in enumerate(db_ids[:2]):
        vox = helpers.cad_voxels(cad_db, cad_id)
        box = OrientedBox.from_yaw([2.0 * i, 0.5, 1.0], vox.extents, 0.4 * i, up="z")
        pts = helpers.voxel_center_points(vox.occupancy, box.extents, box.rotation, box.center)
        objects.append({"points": pts, "box": box})
        boxes.append(box)
    with CadretClient(server) as cadret:
        top = [r.matches[0] for r in cadret.retrieve(objects, top_k=1).results]
        glb = cadret.retrieve_scene(objects, include_points=True, top_k=1)
        scene = trimesh.load(io.BytesIO(glb), file_type="glb")
        for i, box in enumerate(boxes):
            world = [trimesh.transform_points(scene.geometry[g].vertices, m)
                     for m, g in (scene.graph[n] for n in scene.graph.nodes_geometry
                                  if n.startswith(f"object_{i}/"))]
            local = box.world_to_box(np.concatenate(world))
            np.testing.assert_allclose(local.min(axis=0), -box.extents / 2, atol=1e-5)
            np.testing.assert_allclose(local.max(axis=0), box.extents / 2, atol=1e-5)
        assert any(name.startswith("points_") for name in scene.graph.nodes)
        obj = cadret.mesh(top[0].cad_id)
        glb_mesh = top[0].mesh(format="glb")
        np.testing.assert_allclose(glb_mesh.bounds, obj.bounds, atol=1e-6)


def test_cli_scene_out(make_live_server, cad_db, db_ids, helpers, tmp_path, capsys):
    from cadret.cli import main

    server = make_live_server()
    vox = helpers.cad_voxels(cad_db, db_ids[9])
    pts = helpers.voxel_center_points(vox.occupancy, vox.extents, np.eye(3), np.array([1.0, 2.0, 3.0]))
    np.save(tmp_path / "pts.npy", pts)
    out = tmp_path / "scene.glb"
    assert main(["retrieve", "--points", str(tmp_path / "pts.npy"), "--center", "1", "2", "3",
                 "--extents", *map(str, vox.extents), "--url", server, "--scene-out", str(out),
                 "--scene-points"]) == 0
    assert db_ids[9] in capsys.readouterr().out
    scene = trimesh.load(out, file_type="glb")
    assert any(n.startswith("object_0/") for n in scene.graph.nodes_geometry)
    assert any(n.startswith("points_") for n in scene.graph.nodes)
