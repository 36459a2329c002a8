"""binvox read/write (x-z-y order) and the Scan2CAD / JointEmbedding `.df` grids."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from geometry import load_mesh
from geometry.binvox import BinvoxError, encode_binvox, read_binvox, write_binvox
from geometry.df import GridFileError, read_df, read_grid


@pytest.mark.parametrize("dim,share", [(1, 1.0), (8, 0.3), (32, 0.05), (64, 0.5)])
def test_binvox_roundtrip_exact(tmp_path, dim, share):
    rng = np.random.default_rng(dim)
    occ = rng.random((dim, dim, dim)) < share
    occ[0, 0, : min(dim, 3)] = True  # long and short runs alike
    path = tmp_path / "grid.binvox"
    write_binvox(path, occ, translate=(-0.5, 0.25, 1.0 / 3.0), scale=0.75)
    back = read_binvox(path)
    assert back.occupancy.dtype == bool and np.array_equal(back.occupancy, occ)
    np.testing.assert_array_equal(back.translate, [-0.5, 0.25, 1.0 / 3.0])
    assert back.scale == 0.75
    # rewriting gives the same bytes
    assert encode_binvox(back.occupancy, back.translate, back.scale) == path.read_bytes()


def test_binvox_axis_order_is_x_z_y(tmp_path):
    # a single voxel at [x, y, z] = [1, 2, 3] in a 4^3 grid: stored index x*16 + z*4 + y
    occ = np.zeros((4, 4, 4), dtype=bool)
    occ[1, 2, 3] = True
    data = encode_binvox(occ)
    body = np.frombuffer(data.split(b"data\n", 1)[1], dtype=np.uint8)
    flat = np.repeat(body[0::2], body[1::2])
    assert np.flatnonzero(flat).tolist() == [1 * 16 + 3 * 4 + 2]
    assert 255 >= body[1::2].max()


def test_binvox_long_runs_split_at_255(tmp_path):
    occ = np.ones((8, 8, 8), dtype=bool)  # one run of 512
    body = np.frombuffer(encode_binvox(occ).split(b"data\n", 1)[1], dtype=np.uint8)
    assert body[1::2].tolist() == [255, 255, 2]


def test_binvox_malformed(tmp_path):
    path = tmp_path / "bad.binvox"
    path.write_bytes(b"#binvox 1\ndim 4 4 4\ntranslate 0 0 0\nscale 1\ndata\n\x01\x10")
    with pytest.raises(BinvoxError, match="bad.binvox"):
        read_binvox(path)
    path.write_bytes(b"not a binvox")
    with pytest.raises(BinvoxError, match="bad.binvox"):
        read_binvox(path)


def test_real_binvox_matches_mesh_box(shapenet_models):
    for path in shapenet_models:
        grid = read_binvox(path.with_name("model_normalized.solid.binvox"))
        assert grid.occupancy.shape == (128, 128, 128)
        mesh = load_mesh(path)
        lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
        centers = grid.voxel_centers()
        voxel = grid.scale / 128
        # the occupied voxels span the mesh's box (up to one voxel), in [x, y, z] order
        np.testing.assert_allclose(centers.min(axis=0), lo, atol=voxel)
        np.testing.assert_allclose(centers.max(axis=0), hi, atol=voxel)


def test_df_synthetic_layout(tmp_path):
    dims = (3, 4, 5)
    data = np.arange(np.prod(dims), dtype=np.float32)  # x fastest
    m = np.arange(16, dtype=np.float32)
    path = tmp_path / "g.df"
    path.write_bytes(struct.pack("<3I", *dims) + struct.pack("<f", 0.5) + m.tobytes() + data.tobytes())
    grid = read_df(path)
    assert grid.dims == dims and grid.voxel_size == 0.5
    assert grid.data[1, 0, 0] == 1.0 and grid.data[0, 1, 0] == 3.0 and grid.data[0, 0, 1] == 12.0
    np.testing.assert_array_equal(grid.grid_to_world, m.reshape(4, 4))
    vox = tmp_path / "g.vox"
    vox.write_bytes(path.read_bytes())
    np.testing.assert_array_equal(read_grid(vox).grid_to_world, m.reshape(4, 4).T)
    path.write_bytes(path.read_bytes()[:-4])
    with pytest.raises(GridFileError, match="g.df"):
        read_df(path)


def test_real_df_header_and_surface(realdata, shapenet_models):
    files = sorted((realdata / "shapenet-df").glob("*/*__0__.df"))
    assert len(files) == 6
    for path in files:
        grid = read_df(path)
        assert grid.dims == (32, 32, 32)
        assert grid.voxel_size == 1.0
        np.testing.assert_array_equal(grid.grid_to_world[3], [0, 0, 0, 1])
        assert np.all(np.isfinite(grid.data))
        # the mesh surface lies where the distance field is small: checks axis order + matrix
        synset, model = path.parent.name, path.name.split("__")[0]
        mesh = load_mesh(realdata / "shapenet-v2" / synset / model / "models" / "model_normalized.obj")
        inv = np.linalg.inv(grid.grid_to_world)
        idx = np.rint(mesh.vertices @ inv[:3, :3].T + inv[:3, 3]).astype(int)
        idx = np.clip(idx, 0, 31)
        at_surface = np.abs(grid.data[idx[:, 0], idx[:, 1], idx[:, 2]])
        assert np.median(at_surface) < 1.0
        assert np.median(np.abs(grid.data)) > 3.0
