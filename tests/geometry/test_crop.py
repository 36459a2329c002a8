"""Crops to oriented boxes: padding margin, rigid-motion invariance, empty crops, mesh crops."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from geometry import (
    GridSpec,
    OrientedBox,
    crop_mesh_points,
    crop_points,
    placement,
    voxelize_crop,
    voxelize_mesh,
)
from geometry.box import quaternion_to_matrix
from geometry.grid import iou
from geometry.placement import apply_transform


def test_crop_keeps_exactly_the_padded_box():
    rng = np.random.default_rng(0)
    box = OrientedBox.from_yaw([1.0, 2.0, 0.5], [1.0, 0.5, 2.0], 0.7, up="z")
    spec = GridSpec()
    pts = box.box_to_world(rng.uniform(-1.5, 1.5, size=(20000, 3)) * box.extents)
    local = crop_points(pts, box, spec)
    half = box.extents / 2 + spec.margin(box.extents)
    assert len(local) > 0 and np.all(np.abs(local) <= half + 1e-12)
    # everything the crop dropped lies outside the padded box
    inside = np.all(np.abs(box.world_to_box(pts)) < half - 1e-9, axis=1)
    assert inside.sum() <= len(local)
    grid = voxelize_crop(pts, box, spec)
    # every kept point has a voxel: nothing is lost between crop and voxelisation
    assert grid.count > 0 and grid.occupancy[0].any() and grid.occupancy[-1].any()


def test_rigid_motion_of_points_and_box_leaves_crop_unchanged():
    rng = np.random.default_rng(1)
    spec = GridSpec()
    for _ in range(5):
        box = OrientedBox.from_quaternion(rng.normal(size=3), rng.uniform(0.3, 2.0, 3), rng.normal(size=4))
        pts = box.box_to_world(rng.uniform(-0.7, 0.7, size=(5000, 3)) * box.extents)
        r = quaternion_to_matrix(rng.normal(size=4))
        t = rng.normal(size=3) * 5
        moved_pts = pts @ r.T + t
        moved_box = OrientedBox(r @ box.center + t, box.extents, r @ box.rotation)
        a = voxelize_crop(pts, box, spec)
        b = voxelize_crop(moved_pts, moved_box, spec)
        assert np.array_equal(a.occupancy, b.occupancy)
        np.testing.assert_array_equal(a.scale, b.scale)


def test_empty_crop_reported_as_empty():
    box = OrientedBox([0, 0, 0], [1, 1, 1], np.eye(3))
    far = np.full((100, 3), 50.0)
    assert crop_points(far, box).shape == (0, 3)
    grid = voxelize_crop(far, box)
    assert grid.is_empty and grid.count == 0
    assert voxelize_crop(np.zeros((0, 3)), box).is_empty


def test_crop_rejects_bad_points():
    box = OrientedBox([0, 0, 0], [1, 1, 1], np.eye(3))
    with pytest.raises(ValueError, match="points_world"):
        crop_points(np.zeros((10, 2)), box)


def test_crop_mesh_points_match_mesh_voxels():
    """Dense surface samples of a mesh crop voxelise like the surface voxeliser."""
    mesh = trimesh.creation.box(extents=(1.0, 0.8, 0.6))
    box = OrientedBox([0, 0, 0], [1.0, 0.8, 0.6], np.eye(3))
    spec = GridSpec()
    local = crop_mesh_points(mesh, box, spec, density=8.0, seed=0)
    again = crop_mesh_points(mesh, box, spec, density=8.0, seed=0)
    assert np.array_equal(local, again)  # deterministic
    from geometry import voxelize_points

    # the samples on the max faces land in the first padding layer; compare the inner block
    sampled = voxelize_points(local * (1 - 1e-9), box.extents, spec).occupancy
    surface = voxelize_mesh(mesh, spec, solid=False).occupancy
    assert iou(sampled, surface) > 0.95


def test_crop_mesh_points_outside_box_is_empty():
    mesh = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    box = OrientedBox([10, 0, 0], [1.0, 1.0, 1.0], np.eye(3))
    assert crop_mesh_points(mesh, box).shape == (0, 3)


def test_crop_mesh_points_refuses_more_samples_than_allowed():
    """A triangle 2 km wide through a 1 m box asked for 3e9 samples (75 GB) before any check."""
    from types import SimpleNamespace

    huge = SimpleNamespace(vertices=np.array([[-1000.0, -1000, 0], [1000, -1000, 0], [0, 1000, 0]]),
                           faces=np.array([[0, 1, 2]]))
    box = OrientedBox([0, 0, 0], [1.0, 1.0, 1.0], np.eye(3))
    with pytest.raises(ValueError, match="surface samples"):
        crop_mesh_points(huge, box, max_samples=1_000_000)
    mesh = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    assert len(crop_mesh_points(mesh, box, max_samples=1_000_000)) > 0  # a normal mesh passes
    tiny = OrientedBox([0, 0, 0], [1e-320, 1.0, 1.0], np.eye(3))  # its voxel volume underflows
    with pytest.raises(ValueError, match="surface samples"):
        crop_mesh_points(mesh, tiny)


def test_placement_maps_cad_box_onto_scan_box():
    rng = np.random.default_rng(3)
    cad_lo, cad_hi = np.array([-0.3, -0.2, -0.25]), np.array([0.3, 0.45, 0.2])
    cad_center, cad_ext = (cad_lo + cad_hi) / 2, cad_hi - cad_lo
    scan_box = OrientedBox.from_yaw([2.0, 1.0, 0.4], [0.6, 0.9, 0.5], 1.1, up="z")
    m = placement(cad_center, cad_ext, scan_box)
    signs = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=float)
    cad_corners = cad_lo + signs * cad_ext
    np.testing.assert_allclose(apply_transform(m, cad_corners), scan_box.corners(), atol=1e-12)
    # a CAD point at its box centre goes to the scan box centre
    np.testing.assert_allclose(apply_transform(m, cad_center[None]), scan_box.center[None], atol=1e-12)
    with pytest.raises(ValueError, match="cad_extents"):
        placement(cad_center, [0.1, 0.0, 0.1], scan_box)
    del rng


def test_placements_of_many_cads_put_each_cad_box_onto_the_scan_box():
    from geometry.placement import placements

    rng = np.random.default_rng(4)
    centers, extents = rng.normal(size=(6, 3)), rng.uniform(0.2, 2.0, (6, 3))
    scan_box = OrientedBox.from_yaw([1.0, -2.0, 0.3], [0.5, 0.8, 1.2], -0.7, up="z")
    ms = placements(centers, extents, scan_box)
    assert ms.shape == (6, 4, 4)
    signs = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=float) - 0.5
    for c, e, m in zip(centers, extents, ms, strict=True):
        np.testing.assert_allclose(apply_transform(m, c + signs * e), scan_box.corners(), atol=1e-12)
        np.testing.assert_allclose(m[3], [0, 0, 0, 1])


def test_unit_box_matrices_map_each_cad_box_onto_the_unit_box_for_any_leading_shape():
    from geometry.placement import unit_box_matrices

    rng = np.random.default_rng(5)
    centers, extents = rng.normal(size=(2, 3, 3)), rng.uniform(0.2, 2.0, (2, 3, 3))
    ms = unit_box_matrices(centers, extents)
    assert ms.shape == (2, 3, 4, 4)
    signs = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=float) - 0.5
    for q in range(2):
        for k in range(3):
            corners = centers[q, k] + signs * extents[q, k]
            np.testing.assert_allclose(apply_transform(ms[q, k], corners), signs, atol=1e-12)
            np.testing.assert_allclose(ms[q, k, 3], [0, 0, 0, 1])
    # a placement is the scan box's matrix times it
    scan_box = OrientedBox.from_yaw([1.0, -2.0, 0.3], [0.5, 0.8, 1.2], -0.7, up="z")
    np.testing.assert_allclose(placement(centers[1, 2], extents[1, 2], scan_box),
                               scan_box.matrix() @ ms[1, 2], atol=1e-12)


def test_voxelize_crop_equals_crop_then_voxelize_with_nan_rows():
    from geometry import voxelize_points

    rng = np.random.default_rng(4)
    box = OrientedBox.from_yaw([0.2, 0.1, 0.0], [1.0, 0.7, 0.4], 0.3, up="z")
    pts = rng.uniform(-1, 1, size=(20000, 3))
    pts[::97] = np.nan
    with np.errstate(invalid="ignore"):
        one = voxelize_crop(pts, box)
        two = voxelize_points(crop_points(pts, box), box.extents)
    assert np.array_equal(one.occupancy, two.occupancy) and not one.is_empty


def _boundary_distance(coords: np.ndarray, spec: GridSpec) -> np.ndarray:
    """(N, 3) distance in voxels of each two-step coordinate to the nearest place where its
    voxel changes: an integer, or an edge of voxel_indices' face band (1e-6 voxel)."""
    lo, hi = spec.padding, spec.resolution - spec.padding
    edges = np.stack([np.abs(coords - np.round(coords)), np.abs(coords - (hi + 1e-6)),
                      np.abs(coords - (lo - 1e-6))])
    return edges.min(axis=0)


def test_voxelize_crop_equals_crop_then_voxelize_exactly_away_from_voxel_boundaries():
    """The documented relation, first half: no point within rounding of a voxel boundary
    (the case of generic points), so the grids are equal, voxel for voxel."""
    from geometry import voxelize_points

    rng = np.random.default_rng(11)
    spec = GridSpec()
    for trial in range(20):
        box = OrientedBox.from_yaw(rng.uniform(-5, 5, 3), rng.uniform(0.1, 3.0, 3),
                                   rng.uniform(-np.pi, np.pi), up="z" if trial % 2 else "y")
        pts = box.center + rng.uniform(-0.8, 0.8, size=(5000, 3)) * box.extents
        c2 = spec.to_continuous((pts - box.center) @ box.rotation, box.extents)
        assert _boundary_distance(c2, spec).min() > 1e-9  # generic points: the first case
        one = voxelize_crop(pts, box, spec)
        two = voxelize_points(crop_points(pts, box, spec), box.extents, spec)
        assert np.array_equal(one.occupancy, two.occupancy) and not one.is_empty
        assert np.array_equal(one.scale, two.scale) and np.array_equal(one.extents, two.extents)


def test_voxelize_crop_differs_from_crop_then_voxelize_only_at_boundaries_by_one_voxel():
    """The documented relation, second half: points exactly on voxel boundaries (and on the
    box faces) may land in the neighbouring voxel along the axes where they sit on a
    boundary, or on the other side of the grid's outer face; nowhere else."""
    from geometry import voxelize_points

    rng = np.random.default_rng(12)
    spec = GridSpec()
    r = spec.resolution
    for _ in range(6):
        box = OrientedBox.from_yaw(rng.uniform(-5, 5, 3), rng.uniform(0.1, 3.0, 3),
                                   rng.uniform(-np.pi, np.pi), up="z")
        # integer continuous coordinates (voxel corners), some axes moved off the boundary
        c = rng.integers(-1, r + 2, size=(150, 3)).astype(np.float64)
        off = rng.random((150, 3)) < 0.3
        c[off] += 0.5
        local = ((c - spec.padding) / spec.inner - 0.5) * box.extents
        pts = local @ box.rotation.T + box.center
        c2 = spec.to_continuous((pts - box.center) @ box.rotation, box.extents)
        near = _boundary_distance(c2, spec) < 1e-9  # (N, 3)
        for p, c_p, near_p in zip(pts, c2, near, strict=True):
            a = np.argwhere(voxelize_crop(p[None], box, spec).occupancy)
            b = np.argwhere(voxelize_points(crop_points(p[None], box, spec), box.extents,
                                            spec).occupancy)
            if not near_p.any():
                assert np.array_equal(a, b)
            elif len(a) and len(b):
                step = np.abs(a[0] - b[0])
                assert step.max() <= 1 and not np.any(step[~near_p]), (c_p, a, b)
            elif len(a) or len(b):  # in one grid only: the point is on the grid's outer face
                on_edge = near_p & ((np.abs(c_p) < 1e-9) | (np.abs(c_p - r) < 1e-9))
                assert on_edge.any(), (c_p, a, b)
