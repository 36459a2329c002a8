"""Every sample ShapeNet v2 model voxelises, and agrees with its shipped solid binvox.

Reference: ``model_normalized.solid.binvox`` (128^3, cubic, aspect kept) resampled into our
box-filled 32^3 grid of the mesh's AABB (``geometry.binvox.resample_binvox``: a voxel is
occupied when it holds the centre of an occupied binvox voxel). IoU reached (measured):

| model | category | IoU |
|---|---|---|
| 02747177/85d8a1ad55fa646878725384d6baf445 | trash bin | 0.826 |
| 03001627/235c8ef29ef5fc5bafd49046c1129780 | chair | 0.885 |
| 03001627/2c03bcb2a133ce28bb6caad47eee6580 | chair | 0.895 |
| 03001627/b4371c352f96c4d5a6fee8e2140acec9 | chair | 0.929 |
| 03001627/bdc892547cceb2ef34dedfee80b7006 | chair | 0.723 |
| 04379243/142060f848466cad97ef9a13efb5e3f7 | table | 0.616 |

The gap is discretisation, not misalignment: thin parts (a 0.017-thick table top, chair slats)
are one voxel in our grid but binvox marks every fine voxel the surface touches, so after
pooling they straddle two of ours; and open tubes (the table's central post) are filled by
binvox but not by hole filling.
"""

from __future__ import annotations

import numpy as np

from geometry import GridSpec, load_mesh, mesh_box, voxelize_mesh
from geometry.binvox import read_binvox, resample_binvox
from geometry.grid import iou

# measured IoU minus 0.03
MIN_IOU = {
    "85d8a1ad55fa646878725384d6baf445": 0.79,
    "235c8ef29ef5fc5bafd49046c1129780": 0.85,
    "2c03bcb2a133ce28bb6caad47eee6580": 0.86,
    "b4371c352f96c4d5a6fee8e2140acec9": 0.89,
    "bdc892547cceb2ef34dedfee80b7006": 0.69,
    "142060f848466cad97ef9a13efb5e3f7": 0.58,
}


def test_solid_voxels_agree_with_shipped_binvox(shapenet_models):
    spec = GridSpec()
    ious = {}
    for path in shapenet_models:
        model_id = path.parent.parent.name
        mesh = load_mesh(path)
        grid = voxelize_mesh(mesh, spec, solid=True)
        assert grid.occupancy.shape == (32, 32, 32) and not grid.is_empty
        np.testing.assert_allclose(np.linalg.norm(grid.scale), 1.0, rtol=1e-6)
        # the object spans the inner 28 voxels on every axis and leaves the padding empty
        for axis in range(3):
            span = np.flatnonzero(grid.occupancy.any(axis=tuple(a for a in range(3) if a != axis)))
            assert (span.min(), span.max()) == (2, 29)
        box = mesh_box(mesh)
        reference = resample_binvox(read_binvox(path.with_name("model_normalized.solid.binvox")), box, spec)
        ious[model_id] = iou(grid.occupancy, reference)
        # solid is a superset of the surface
        surface = voxelize_mesh(mesh, spec, solid=False).occupancy
        assert np.all(grid.occupancy[surface])
    for model_id, value in ious.items():
        assert value >= MIN_IOU.get(model_id, 0.6), f"{model_id}: IoU {value:.3f}"
    assert np.mean(list(ious.values())) >= 0.78, ious
