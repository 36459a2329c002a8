"""OrientedBox: constructors, transforms, validation, the 90-degree heading ambiguity."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geometry import GridSpec, OrientedBox, voxelize_crop
from geometry.box import quaternion_to_matrix


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return quaternion_to_matrix(q)


def test_from_yaw_z_up_maps_box_up_to_world_z_right_handed():
    box = OrientedBox.from_yaw([1, 2, 3], [1, 2, 3], 0.3, up="z")
    r = box.rotation
    np.testing.assert_allclose(r[:, 1], [0, 0, 1], atol=1e-12)  # box +Y -> world +Z
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(r[:, 0], [math.cos(0.3), math.sin(0.3), 0], atol=1e-12)
    # at yaw 0 the front (-Z) faces world +Y
    front = OrientedBox.from_yaw([0, 0, 0], [1, 1, 1], 0.0, up="z").rotation @ [0, 0, -1]
    np.testing.assert_allclose(front, [0, 1, 0], atol=1e-12)


def test_from_yaw_y_up():
    box = OrientedBox.from_yaw([0, 0, 0], [1, 1, 1], math.pi / 2, up="y")
    np.testing.assert_allclose(box.rotation[:, 1], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(box.rotation @ [1, 0, 0], [0, 0, -1], atol=1e-12)


def test_quaternion_roundtrip_and_transforms():
    rng = np.random.default_rng(0)
    for _ in range(20):
        r = random_rotation(rng)
        box = OrientedBox.from_matrix(rng.normal(size=3), rng.uniform(0.1, 2, 3), r)
        again = OrientedBox.from_quaternion(box.center, box.extents, box.quaternion())
        assert again.is_close(box, atol=1e-9)
        pts = rng.normal(size=(50, 3))
        np.testing.assert_allclose(box.box_to_world(box.world_to_box(pts)), pts, atol=1e-12)
        # matrix(): unit-box corners -> world corners
        unit = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)]) - 0.5
        hom = np.c_[unit, np.ones(8)] @ box.matrix().T
        np.testing.assert_allclose(hom[:, :3], box.corners(), atol=1e-12)


def test_from_scan2cad_matches_corner_formula():
    rng = np.random.default_rng(1)
    q = rng.normal(size=4)
    trs = {"translation": [1.0, -2.0, 0.5], "rotation": q.tolist(), "scale": [0.8, 1.2, 0.9]}
    bbox, center = np.array([0.3, 0.4, 0.2]), np.array([0.01, -0.05, 0.02])
    box = OrientedBox.from_scan2cad(trs, bbox, center)
    r = quaternion_to_matrix(q)
    signs = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)]) * 2.0 - 1.0
    expected = (r @ (np.array(trs["scale"]) * (center + bbox * signs)).T).T + trs["translation"]
    np.testing.assert_allclose(box.corners(), expected, atol=1e-12)


@pytest.mark.parametrize(
    "extents", [[0, 1, 1], [1, -1, 1], [1, float("nan"), 1], [1, 1], [float("inf"), 1, 1]]
)
def test_bad_extents_raise_naming_the_field(extents):
    with pytest.raises(ValueError, match="extents"):
        OrientedBox([0, 0, 0], extents, np.eye(3))


@pytest.mark.parametrize(
    "rotation",
    [
        np.diag([1.0, 1.0, 1.1]),  # not orthonormal
        np.diag([1.0, 1.0, -1.0]),  # reflection, det -1
        np.ones((3, 3)),
        np.eye(2),
        np.full((3, 3), np.nan),
    ],
)
def test_bad_rotation_raises_naming_the_field(rotation):
    with pytest.raises(ValueError, match="rotation"):
        OrientedBox([0, 0, 0], [1, 1, 1], rotation)


def test_bad_center_and_quaternion():
    with pytest.raises(ValueError, match="center"):
        OrientedBox([0, np.nan, 0], [1, 1, 1], np.eye(3))
    with pytest.raises(ValueError, match="quat"):
        OrientedBox.from_quaternion([0, 0, 0], [1, 1, 1], [0, 0, 0, 0])
    with pytest.raises(ValueError, match="up"):
        OrientedBox.from_yaw([0, 0, 0], [1, 1, 1], 0.0, up="x")


def test_box_is_immutable():
    box = OrientedBox([0, 0, 0], [1, 2, 3], np.eye(3))
    with pytest.raises(ValueError):
        box.extents[0] = 5.0


def test_heading_ambiguity_swapped_extents_same_box_after_canonical():
    rng = np.random.default_rng(2)
    for up in ("y", "z"):
        for _ in range(10):
            yaw = rng.uniform(-math.pi, math.pi)
            c = rng.normal(size=3)
            a, b, h = rng.uniform(0.3, 2.0, 3)
            box1 = OrientedBox.from_yaw(c, [a, h, b], yaw, up=up)
            # the same physical box: X/Z extents swapped, heading turned by 90 degrees
            box2 = OrientedBox.from_yaw(c, [b, h, a], yaw + math.pi / 2, up=up)
            np.testing.assert_allclose(
                np.sort(box1.corners(), axis=0), np.sort(box2.corners(), axis=0), atol=1e-9
            )
            can1, can2 = box1.canonical(), box2.canonical()
            assert can1.is_close(can2, atol=1e-9)
            assert can1.extents[0] >= can1.extents[2]
            # and the crops agree voxel for voxel after canonicalisation
            pts = rng.uniform(-1, 1, size=(3000, 3)) * 1.5 + c
            g1 = voxelize_crop(pts, can1, GridSpec()).occupancy
            g2 = voxelize_crop(pts, can2, GridSpec()).occupancy
            assert np.array_equal(g1, g2)
            # without canonicalisation the two grids are the same content turned by 90 degrees
            raw1 = voxelize_crop(pts, box1, GridSpec()).occupancy
            raw2 = voxelize_crop(pts, box2, GridSpec()).occupancy
            assert np.array_equal(raw2, np.transpose(raw1, (2, 1, 0))[::-1, :, :])


def test_canonical_is_idempotent_and_keeps_up():
    rng = np.random.default_rng(3)
    for _ in range(10):
        box = OrientedBox(rng.normal(size=3), rng.uniform(0.2, 2, 3), random_rotation(rng))
        can = box.canonical()
        np.testing.assert_allclose(can.rotation[:, 1], box.rotation[:, 1], atol=1e-12)
        assert can.canonical().is_close(can, atol=1e-12)
        np.testing.assert_allclose(
            np.sort(can.corners(), axis=0), np.sort(box.corners(), axis=0), atol=1e-9
        )
