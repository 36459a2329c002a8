"""Voxelisation of points and meshes on synthetic primitives: the box-filled grid contract."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from geometry import GridSpec, OrientedBox, VoxelGrid, scale_vector, voxelize_mesh, voxelize_points
from geometry.grid import iou


def test_grid_spec_contract():
    spec = GridSpec()
    assert (spec.resolution, spec.padding, spec.inner) == (32, 2, 28)
    np.testing.assert_allclose(spec.margin([2.8, 1.4, 0.28]), [0.2, 0.1, 0.02])
    for bad in (dict(resolution=0), dict(padding=-1), dict(resolution=4, padding=2)):
        with pytest.raises(ValueError):
            GridSpec(**bad)


def test_scale_vector_unit_norm():
    s = scale_vector([3.0, 4.0, 12.0])
    assert s.dtype == np.float32
    np.testing.assert_allclose(s, [3 / 13, 4 / 13, 12 / 13], rtol=1e-6)
    with pytest.raises(ValueError, match="extents"):
        scale_vector([1.0, 0.0, 1.0])


def test_point_index_formula():
    ext = np.array([2.0, 1.0, 4.0])
    spec = GridSpec()
    # the corner -e/2 lands in voxel P, a point just inside +e/2 in voxel R - P - 1
    pts = np.array([-ext / 2, ext / 2 * (1 - 1e-9), [0, 0, 0]])
    grid = voxelize_points(pts, ext, spec)
    assert set(map(tuple, np.argwhere(grid.occupancy))) == {(2, 2, 2), (29, 29, 29), (16, 16, 16)}
    # points beyond the padding are dropped, not clipped
    far = voxelize_points(np.array([[0, 0, 10.0], [0, 0, -2.3]]), ext, spec)
    assert far.is_empty


def test_empty_points_give_empty_grid():
    grid = voxelize_points(np.zeros((0, 3)), [1, 1, 1])
    assert isinstance(grid, VoxelGrid) and grid.is_empty and grid.occupancy.shape == (32, 32, 32)


@pytest.mark.parametrize("extents", [(1.0, 1.0, 1.0), (2.0, 0.5, 1.0), (0.3, 1.7, 0.9)])
@pytest.mark.parametrize("resolution,padding", [(32, 2), (16, 1), (24, 0)])
def test_solid_box_fills_the_inner_cube(extents, resolution, padding):
    """A solid box voxelises (in its own AABB) to exactly the inner (R - 2P)^3 block."""
    spec = GridSpec(resolution, padding)
    mesh = trimesh.creation.box(extents=extents)
    grid = voxelize_mesh(mesh, spec, solid=True)
    expected = np.zeros(spec.shape, dtype=bool)
    expected[padding : resolution - padding, padding : resolution - padding, padding : resolution - padding] = True
    assert np.array_equal(grid.occupancy, expected)
    assert grid.count / resolution**3 == pytest.approx((spec.inner / resolution) ** 3)
    np.testing.assert_allclose(grid.scale, scale_vector(extents), rtol=1e-6)
    # the surface-only grid is the shell of that block
    shell = voxelize_mesh(mesh, spec, solid=False).occupancy
    n = spec.inner
    assert shell.sum() == n**3 - (n - 2) ** 3


def test_box_in_a_larger_box_occupies_expected_share():
    """A unit cube inside a box twice as large occupies (inner / 2)^3 voxels."""
    spec = GridSpec()
    mesh = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    outer = OrientedBox([0, 0, 0], [2.0, 2.0, 2.0], np.eye(3))
    grid = voxelize_mesh(mesh, spec, box=outer)
    # the cube spans exactly 14 voxels per axis; its max faces sit on a voxel boundary and
    # mark the next layer too (surface voxels are those the surface touches)
    assert 14**3 <= grid.count <= 15**3
    core = grid.occupancy[9:23, 9:23, 9:23]
    assert core.all()


def test_sphere_solid_volume_close_to_analytic():
    spec = GridSpec()
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    grid = voxelize_mesh(mesh, spec)
    # a voxel is 2 / 28 wide; surface voxels make the grid a bit larger than the ball
    ball = 4 / 3 * np.pi * (spec.inner / 2) ** 3
    assert ball < grid.count < ball * 1.25
    # interior fully filled: the centre slice has no hole
    mid = grid.occupancy[:, :, 16]
    assert mid[8:24, 8:24].all()


def test_open_mesh_does_not_crash_and_keeps_surface():
    mesh = trimesh.creation.box(extents=(1, 1, 1))
    open_mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[2:], process=False)  # one face open
    grid = voxelize_mesh(open_mesh)
    assert not grid.is_empty
    assert grid.count <= 28**3


def test_rotated_box_frame_mesh_equals_axis_aligned():
    """Voxelising a rotated mesh in its rotated box equals voxelising the original in its AABB."""
    rng = np.random.default_rng(0)
    mesh = trimesh.creation.box(extents=(1.0, 0.6, 0.3))
    q = rng.normal(size=4)
    box = OrientedBox.from_quaternion([0.5, -1.0, 2.0], (1.0, 0.6, 0.3), q)
    moved = trimesh.Trimesh(box.box_to_world(mesh.vertices), mesh.faces, process=False)
    a = voxelize_mesh(mesh).occupancy
    b = voxelize_mesh(moved, box=box).occupancy
    assert iou(a, b) > 0.98


def test_bad_inputs():
    with pytest.raises(ValueError, match="points_local"):
        voxelize_points(np.zeros((4, 2)), [1, 1, 1])
    with pytest.raises(ValueError, match="extents"):
        voxelize_points(np.zeros((4, 3)), [1, 0, 1])
    with pytest.raises(ValueError, match="faces"):
        voxelize_mesh(trimesh.Trimesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=int), process=False))
