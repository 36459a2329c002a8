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
