"""`cadret retrieve` against a local index store, with a voxel file and with a points file."""

from __future__ import annotations

import json

import numpy as np


def test_retrieve_local_index(cache_dir, checkpoint_dir, cad_db, db_ids, helpers, tmp_path, capsys):
    from cadret.cli import main

    vox = helpers.cad_voxels(cad_db, db_ids[9])
    grid = tmp_path / "grid.npz"
    np.savez(grid, occupancy=vox.occupancy, scale=vox.scale)
    common = ["--index", str(cache_dir / "index"), "--checkpoint", str(checkpoint_dir), "--json"]
    assert main(["retrieve", "--voxels", str(grid), "--top-k", "2", *common]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert answer["results"][0]["matches"][0]["cad_id"] == db_ids[9]

    pts = helpers.voxel_center_points(vox.occupancy, vox.extents, np.eye(3), np.array([1.0, 2.0, 3.0]))
    points = tmp_path / "pts.npy"
    np.save(points, pts)
    args = ["retrieve", "--points", str(points), "--center", "1", "2", "3",
            "--extents", *map(str, vox.extents), *common]
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out)["results"][0]["matches"][0]["cad_id"] == db_ids[9]
    # a points file without a box is refused with a message naming the options
    assert main(["retrieve", "--points", str(points), *common]) == 2
    assert "--center" in capsys.readouterr().err


def test_retrieve_local_options_and_box_forms(cache_dir, checkpoint_dir, cad_db, db_ids, helpers, tmp_path, capsys):
    """The CLI's pipeline options reach the same pipeline as HTTP: a world-axis --size box
    answers as the extents box it describes; --heading-search 1 --rerank 0 ranks by cosine."""
    from cadret.cli import main
    from geometry import OrientedBox

    vox = helpers.cad_voxels(cad_db, db_ids[9])
    box = OrientedBox.from_yaw([1.0, 2.0, 3.0], vox.extents, 0.5, up="z")
    pts = helpers.voxel_center_points(vox.occupancy, box.extents, box.rotation, box.center)
    points = tmp_path / "pts.npy"
    np.save(points, pts)
    common = ["--index", str(cache_dir / "index"), "--checkpoint", str(checkpoint_dir), "--json", "--top-k", "3"]
    dx, dz, dy = vox.extents  # z-up: box Y is world Z, box Z is world -Y at heading 0
    answers = []
    for box_args in (["--extents", *map(str, vox.extents), "--yaw", "0.5", "--up", "z"],
                     ["--size", str(dx), str(dy), str(dz), "--yaw", "0.5"]):
        assert main(["retrieve", "--points", str(points), "--center", "1", "2", "3", *box_args, *common]) == 0
        answers.append(json.loads(capsys.readouterr().out)["results"][0])
    assert [m["cad_id"] for m in answers[0]["matches"]] == [m["cad_id"] for m in answers[1]["matches"]]
    assert answers[0]["matches"][0]["cad_id"] == db_ids[9] and answers[0]["confidence"] > 0.5
    assert main(["retrieve", "--points", str(points), "--center", "1", "2", "3", "--size", str(dx), str(dy), str(dz),
                 "--yaw", "0.5", "--heading-search", "1", "--rerank", "0", *common]) == 0
    plain = json.loads(capsys.readouterr().out)["results"][0]["matches"]
    assert all(m["heading_turns"] == 0 for m in plain)
    assert [m["similarity"] for m in plain] == sorted((m["similarity"] for m in plain), reverse=True)


def test_retrieve_through_the_service(make_live_server, cache_dir, checkpoint_dir, cad_db, db_ids, helpers,
                                      tmp_path, capsys):
    """`cadret retrieve --url` goes through cadret.client over real HTTP: the same answer as
    the local index, the API's errors printed with their code and field."""
    from cadret.cli import main

    server = make_live_server()
    vox = helpers.cad_voxels(cad_db, db_ids[9])
    pts = helpers.voxel_center_points(vox.occupancy, vox.extents, np.eye(3), np.array([1.0, 2.0, 3.0]))
    points = tmp_path / "pts.npy"
    np.save(points, pts)
    query = ["retrieve", "--points", str(points), "--center", "1", "2", "3", "--extents", *map(str, vox.extents),
             "--top-k", "3", "--json"]
    assert main([*query, "--url", server]) == 0
    remote = json.loads(capsys.readouterr().out)
    assert main([*query, "--index", str(cache_dir / "index"), "--checkpoint", str(checkpoint_dir)]) == 0
    local = json.loads(capsys.readouterr().out)
    assert remote["results"][0]["matches"][0]["cad_id"] == db_ids[9]
    assert [m["cad_id"] for m in remote["results"][0]["matches"]] == [m["cad_id"] for m in local["results"][0]["matches"]]
    assert main(["retrieve", "--points", str(points), "--center", "1", "2", "3", "--url", server, "--top-k", "2",
                 "--extents", "0", "1", "1"]) == 1
    err = capsys.readouterr().err
    assert "HTTP 422 invalid_input at objects[0].box.extents" in err
    assert main([*query, "--index", str(cache_dir / "index"), "--checkpoint", str(checkpoint_dir),
                 "--scene-out", str(tmp_path / "scene.glb")]) == 2
    assert "--scene-out needs the service" in capsys.readouterr().err
    assert not (tmp_path / "scene.glb").exists()
