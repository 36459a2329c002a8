"""ScanNet scene reader on the real scene0000_00, the PLY reader, minimal-area boxes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geometry import GridSpec, OrientedBox, crop_points, voxelize_crop
from readers.ply import read_ply, write_ply
from readers.scannet import minimal_area_box, read_axis_alignment, read_scene

# the real axisAlignment of scene0000_00 (../shared/realdata/SOURCES.md; absent from the sample)
ALIGN = np.array(
    [0.945519, 0.325568, 0, -5.384390, -0.325568, 0.945519, 0, -2.871780, 0, 0, 1, -0.064350, 0, 0, 0, 1]
).reshape(4, 4)
FURNITURE = {"bed", "couch", "table", "stool", "trashcan", "cabinet", "bookshelf", "desk", "nightstand"}


@pytest.fixture(scope="module")
def scene(scene_dir):
    return read_scene(scene_dir, axis_alignment=ALIGN, aligned=True)


def test_scene_loads(scene):
    assert scene.scene_id == "scene0000_00"
    assert scene.vertices.shape == (81369, 3) and scene.faces.shape == (153587, 3)
    assert scene.colors.dtype == np.uint8 and scene.labels is not None
    assert len(scene.instances) == 55
    labels = {i.label for i in scene.instances}
    assert FURNITURE <= labels
    # instances do not share vertices
    all_idx = np.concatenate([i.vertex_indices for i in scene.instances])
    assert len(all_idx) == len(np.unique(all_idx))


def test_instance_boxes_up_aligned_and_tight(scene):
    for inst in scene.instances:
        box = inst.box
        np.testing.assert_allclose(box.rotation[:, 1], [0, 0, 1], atol=1e-12)  # box +Y = world up
        assert box.extents[0] >= box.extents[2] - 1e-12  # canonical heading
        local = box.world_to_box(inst.points)
        half = box.extents / 2
        assert np.all(np.abs(local) <= half + 1e-6)
        # tight: points touch both faces along every axis (up to the minimal extent)
        assert np.all(local.max(axis=0) >= half - 1e-6) and np.all(local.min(axis=0) <= -half + 1e-6)


def test_boxes_have_minimal_floor_area(scene):
    """No heading on a 1-degree sweep gives a smaller floor rectangle."""
    for inst in scene.instances:
        if inst.label not in FURNITURE:
            continue
        xy = inst.points[:, :2]
        area = inst.box.extents[0] * inst.box.extents[2]
        for deg in range(0, 90):
            a = math.radians(deg)
            u = xy @ [math.cos(a), math.sin(a)]
            v = xy @ [-math.sin(a), math.cos(a)]
            assert area <= (np.ptp(u) * np.ptp(v)) + 1e-9


def test_instance_crops_non_empty_and_inside_padded_boxes(scene):
    spec = GridSpec()
    for inst in scene.instances:
        if inst.label not in FURNITURE:
            continue
        local = crop_points(scene.vertices, inst.box, spec)
        half = inst.box.extents / 2 + spec.margin(inst.box.extents)
        assert len(local) >= len(inst.points)
        assert np.all(np.abs(local) <= half + 1e-9)
        grid = voxelize_crop(scene.vertices, inst.box, spec)
        assert not grid.is_empty
        assert grid.occupancy[spec.padding : -spec.padding, spec.padding : -spec.padding, spec.padding : -spec.padding].any()


def test_alignment_only_moves_the_scene(scene_dir, scene):
    raw = read_scene(scene_dir, axis_alignment=ALIGN, aligned=False)
    moved = raw.vertices @ ALIGN[:3, :3].T + ALIGN[:3, 3]
    np.testing.assert_allclose(moved, scene.vertices, atol=1e-9)
    # the same instance gets the same box size in both frames
    for a, b in zip(raw.instances, scene.instances, strict=True):
        # (the published matrix has 6 digits, so it is orthonormal to about 1e-6 only)
        np.testing.assert_allclose(np.sort(a.box.extents), np.sort(b.box.extents), atol=1e-5)
    # the sample's .txt has no axisAlignment: identity without an override
    assert read_axis_alignment(scene_dir / "scene0000_00.txt") is None
    np.testing.assert_array_equal(read_scene(scene_dir).axis_alignment, np.eye(4))


def test_minimal_area_box_recovers_a_rotated_rectangle():
    rng = np.random.default_rng(0)
    true = OrientedBox.from_yaw([1.0, 2.0, 0.5], [2.0, 1.0, 0.6], 0.4, up="z")
    pts = true.box_to_world(rng.uniform(-0.5, 0.5, (4000, 3)) * true.extents)
    pts = np.concatenate([pts, true.corners()])
    box = minimal_area_box(pts)
    assert box.is_close(true.canonical(), atol=1e-9)
    with pytest.raises(ValueError, match="points"):
        minimal_area_box(np.zeros((0, 3)))
    single = minimal_area_box(np.array([[1.0, 2.0, 3.0]]))
    assert np.all(single.extents > 0)


def test_ply_roundtrip(tmp_path):
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(50, 3)).astype(np.float32)
    faces = rng.integers(0, 50, size=(20, 3))
    colors = rng.integers(0, 255, size=(50, 3)).astype(np.uint8)
    labels = rng.integers(0, 40, size=50)
    path = tmp_path / "s.ply"
    write_ply(path, pts, faces, colors, labels)
    back = read_ply(path)
    np.testing.assert_array_equal(back.points, pts.astype(np.float64))
    np.testing.assert_array_equal(back.faces, faces)
    np.testing.assert_array_equal(back.colors, colors)
    np.testing.assert_array_equal(back.vertex["label"], labels)


def test_ply_ascii_and_polygons(tmp_path):
    path = tmp_path / "a.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n"
    )
    data = read_ply(path)
    # the quad split as trimesh splits it (readers.ply is a layer over trimesh's reader)
    assert data.points.shape == (4, 3) and data.faces.tolist() == [[0, 1, 2], [2, 3, 0]]
