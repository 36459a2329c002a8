"""Quarter turns of grids, packed overlaps and scale agreement against plain numpy references."""

from __future__ import annotations

import numpy as np
import pytest

from geometry import OrientedBox, voxelize_crop
from geometry.grid import GridSpec
from geometry.overlap import (
    dilate_packed,
    pack_grids,
    packed_overlap,
    popcounts,
    resize_grid,
    resize_scale,
    scale_agreement,
    surface_shell,
    turn_grid,
    turn_scale,
)


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_turned_grid_is_the_grid_of_the_turned_box(k):
    rng = np.random.default_rng(k)
    box = OrientedBox.from_yaw([0.3, -0.1, 2.0], [0.8, 0.5, 0.3], 0.7, up="z")
    # points inside the box, away from voxel boundaries' rounding: box-frame cell centres
    spec = GridSpec()
    cells = rng.integers(0, spec.inner, size=(400, 3))
    local = (cells + 0.5) / spec.inner - 0.5  # unit box
    world = box.box_to_world(local * box.extents)
    grid = voxelize_crop(world, box, spec)
    turned = voxelize_crop(world, box.turned(k), spec)
    np.testing.assert_array_equal(turn_grid(grid.occupancy, k), turned.occupancy)
    np.testing.assert_allclose(turn_scale(grid.scale, k), turned.scale, rtol=1e-6)


def test_four_turns_are_the_identity_and_two_are_a_half_turn():
    g = np.random.default_rng(0).random((8, 8, 8)) > 0.7
    np.testing.assert_array_equal(turn_grid(turn_grid(g, 1), 3), g)
    np.testing.assert_array_equal(turn_grid(g, 2), g[::-1, :, ::-1])


def test_packed_overlap_matches_bool_reference():
    rng = np.random.default_rng(1)
    q = rng.random((3, 32, 32, 32)) > 0.8
    c = rng.random((5, 32, 32, 32)) > 0.6
    c[4] = False  # an empty CAD grid
    inter = np.einsum("qi,ci->qc", q.reshape(3, -1).astype(int), c.reshape(5, -1).astype(int))
    union = q.reshape(3, 1, -1).sum(-1) + c.reshape(1, 5, -1).sum(-1) - inter
    pq, pc = pack_grids(q), pack_grids(c)
    np.testing.assert_array_equal(popcounts(pc), c.reshape(5, -1).sum(-1))
    np.testing.assert_allclose(packed_overlap(pq, pc, "iou"), inter / union)
    np.testing.assert_allclose(packed_overlap(pq, pc, "coverage"), inter / q.reshape(3, 1, -1).sum(-1))
    with pytest.raises(ValueError, match="kind"):
        packed_overlap(pq, pc, "chamfer")


def test_the_excess_weight_discounts_the_query_voxels_no_cad_explains():
    """A CAD's surface plus clutter as the query: the IoU falls with the clutter; with ``excess`` 0
    the CAD itself scores 1, and a CAD that explains the clutter instead scores below it."""
    r = np.arange(32)
    x, y, z = np.meshgrid(r, r, r, indexing="ij")
    cad = (x == 4) & (y < 20)  # a plate
    other = (z == 30) & (y < 20)  # where the clutter lies
    query = cad | (z == 30) & (y < 10)  # the plate seen, and half of the other plate as clutter
    pq, pc = pack_grids(query[None]), pack_grids(np.stack([cad, other]))
    n_q, n_c, n_o = query.sum(), cad.sum(), other.sum()
    inter_o = (query & other).sum()
    np.testing.assert_allclose(packed_overlap(pq, pc, "iou", excess=0.0)[0], [1.0, inter_o / n_o])
    np.testing.assert_allclose(packed_overlap(pq, pc, "iou", excess=0.5)[0],
                               [n_c / (n_c + 0.5 * (n_q - n_c)), inter_o / (n_o + 0.5 * (n_q - inter_o))])
    np.testing.assert_allclose(packed_overlap(pq, pc, "iou", excess=1.0)[0],
                               [n_c / n_q, inter_o / (n_q + n_o - inter_o)])
    with pytest.raises(ValueError, match="excess"):
        packed_overlap(pq, pc, "iou", excess=-0.5)


def test_scale_agreement():
    s = np.array([[0.6, 0.64, 0.48]]) / np.linalg.norm([0.6, 0.64, 0.48])
    other = np.array([[1.0, 0.0, 0.0], s[0]])
    a = scale_agreement(s, other, tau=0.2)
    assert a[0, 1] == pytest.approx(1.0)
    assert a[0, 0] == pytest.approx(np.exp(-np.sum((s[0] - other[0]) ** 2) / 0.04))
    assert np.all(scale_agreement(s, other, tau=0) == 1)


def test_size_agreement_is_symmetric_in_the_log_ratio_and_neutral_where_unknown():
    from geometry.overlap import size_agreement

    a = size_agreement(2.0, np.array([2.0, 4.0, 1.0, np.nan, 0.0, 2.0 * np.e]), tau=1.0)
    assert a[0] == pytest.approx(1.0)
    assert a[1] == pytest.approx(np.exp(-np.log(2.0) ** 2)) and a[2] == pytest.approx(a[1])  # twice = half
    assert a[3] == 1.0 and a[4] == 1.0  # unknown sizes: no term
    assert a[5] == pytest.approx(np.exp(-1.0))  # a factor e apart: exp(-1) at tau 1
    assert size_agreement(2.0, np.array([4.0]), tau=0.5)[0] == pytest.approx(np.exp(-np.log(2.0) ** 2 / 0.25))
    for size, tau in ((2.0, 0.0), (0.0, 1.0), (float("nan"), 1.0), (-1.0, 1.0)):
        with pytest.raises(ValueError, match="size_agreement"):
            size_agreement(size, np.array([1.0]), tau)


def test_surface_shell_keeps_the_occupied_voxels_with_an_empty_neighbour():
    from geometry.overlap import surface_shell

    g = np.zeros((8, 8, 8), bool)
    g[1:7, 1:7, 1:7] = True  # a 6^3 block: its shell is the block minus the inner 4^3
    shell = surface_shell(g)
    assert shell.sum() == 6**3 - 4**3 and not shell[2:6, 2:6, 2:6].any() and shell[1, 3, 3]
    full = np.ones((4, 4, 4), bool)  # touching the grid's border: the outside counts as empty
    assert surface_shell(full).sum() == 4**3 - 2**3
    both = surface_shell(np.stack([g, g]))
    assert both.shape == (2, 8, 8, 8) and np.array_equal(both[1], shell)


@pytest.mark.parametrize("factors", [(0.94, 1.0, 1.0), (0.94, 1.0, 0.94), (0.8, 0.9, 1.1), (0.7, 1.0, 1.0)])
def test_resized_grid_is_the_grid_of_the_same_points_in_the_scaled_box(factors):
    rng = np.random.default_rng(7)
    box = OrientedBox.from_yaw([0.3, -0.1, 2.0], [0.8, 0.5, 0.3], 0.7, up="z")
    # the surface of a smaller box inside it; the reference is the voxeliser's grid of the same
    # points in the scaled box
    local = rng.uniform(-0.4, 0.4, size=(80_000, 3))
    face = rng.integers(0, 3, len(local))
    local[np.arange(len(local)), face] = np.where(rng.random(len(local)) < 0.5, -0.4, 0.4)
    world = box.box_to_world(local * box.extents)
    spec = GridSpec()
    scaled = OrientedBox(box.center, box.extents * np.asarray(factors), box.rotation)
    reference = voxelize_crop(world, scaled, spec)
    plain = voxelize_crop(world, box, spec)
    resized = resize_grid(plain.occupancy, factors)

    def near(a, b):  # the share of each surface within one voxel of the other
        return packed_overlap(pack_grids(a[None]), pack_grids(b[None]), "tolerant")[0, 0]

    # nearest-voxel resampling moves a face by at most a voxel
    assert near(resized, reference.occupancy) > 0.98
    if min(factors) < 0.9:  # the box changed by several voxels: the grid had to follow it
        assert near(plain.occupancy, reference.occupancy) < 0.8
    np.testing.assert_allclose(resize_scale(plain.scale, factors), reference.scale, rtol=1e-6)
    np.testing.assert_array_equal(resize_grid(plain.occupancy, (1.0, 1.0, 1.0)), plain.occupancy)


def test_dilation_and_the_tolerant_overlap_against_scipy():
    from scipy import ndimage

    rng = np.random.default_rng(4)
    solids = np.zeros((3, 32, 32, 32), bool)
    solids[:, 8:24, 6:26, 10:22] = True
    shells = surface_shell(solids)
    ref = np.stack([ndimage.binary_dilation(g, ndimage.generate_binary_structure(3, 1)) for g in shells])
    got = np.unpackbits(dilate_packed(pack_grids(shells)), axis=1).reshape(ref.shape).astype(bool)
    np.testing.assert_array_equal(got, ref)
    noise = rng.random((2, 32, 32, 32)) < 0.03
    ref = np.stack([ndimage.binary_dilation(g, ndimage.generate_binary_structure(3, 1)) for g in noise])
    got = np.unpackbits(dilate_packed(pack_grids(noise)), axis=1).reshape(ref.shape).astype(bool)
    np.testing.assert_array_equal(got, ref)
    # a shell one voxel off: IoU collapses, the tolerant overlap stays high; itself scores 1
    shifted = np.roll(shells[:1], 1, axis=1)
    a, b = pack_grids(shells[:1]), pack_grids(shifted)
    assert packed_overlap(a, a, "tolerant")[0, 0] == pytest.approx(1.0)
    assert packed_overlap(a, b, "iou")[0, 0] < 0.6 < 0.9 < packed_overlap(a, b, "tolerant")[0, 0]


def test_the_floor_mask_keeps_every_voxel_above_its_layers():
    """Unpacked, the mask is False on exactly the ``layers`` lowest Y slices of the grid."""
    from geometry.overlap import floor_mask

    for r, layers in ((8, 0), (8, 3), (32, 3)):
        keep = np.unpackbits(floor_mask(r, layers)).reshape(r, r, r).astype(bool)
        assert not keep[:, :layers, :].any() and keep[:, layers:, :].all()
    with pytest.raises(ValueError):
        floor_mask(8, 3)[0] = 0  # shared between calls: read-only
