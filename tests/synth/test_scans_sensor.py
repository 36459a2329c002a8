"""Virtual depth camera, noise model, TSDF fusion and room layout of the scan simulator."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from synth.scans.fusion import TSDFVolume
from synth.scans.room import (
    FLOOR,
    WALL,
    RoomConfig,
    _footprint,
    _overlap,
    label_points,
    layout_room,
)
from synth.scans.sensor import (
    Intrinsics,
    NoiseModel,
    absent_faces,
    apply_noise,
    axial_sigma,
    look_at,
    render_depth,
)

INTR = Intrinsics(width=80, height=60, fx=70.0, fy=70.0, cx=39.5, cy=29.5)


def _wall(distance: float, size: float = 20.0) -> trimesh.Trimesh:
    """A plane z = distance facing the camera at the origin (looking along +z)."""
    m = trimesh.creation.box([size, size, 0.01])
    m.apply_translation([0, 0, distance + 0.005])
    return m.subdivide_to_size(1.0)


def _camera_pose() -> np.ndarray:
    return np.eye(4)  # OpenCV camera at the origin looking along +z


def test_render_depth_of_a_plane_is_exact():
    m = _wall(2.0)
    depth, fid = render_depth(m.vertices, m.faces, INTR, _camera_pose())
    assert np.all(fid >= 0)
    np.testing.assert_allclose(depth, 2.0, atol=1e-4)


def test_zbuffer_keeps_the_nearer_surface():
    far, near = _wall(3.0), _wall(1.5, size=0.6)
    m = trimesh.util.concatenate([far, near])
    depth, _ = render_depth(m.vertices, m.faces, INTR, _camera_pose())
    assert depth[30, 40] == pytest.approx(1.5, abs=1e-4)
    assert depth[2, 2] == pytest.approx(3.0, abs=1e-4)


def test_look_at_points_the_optical_axis_at_the_target():
    pose = look_at(np.array([1.0, 2.0, 1.5]), np.array([3.0, 2.0, 0.5]))
    fwd = pose[:3, 2]
    np.testing.assert_allclose(fwd, np.array([2.0, 0.0, -1.0]) / np.sqrt(5), atol=1e-12)
    np.testing.assert_allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3), atol=1e-12)


def test_axial_noise_matches_the_sensor_model():
    m = _wall(2.5)
    depth, fid = render_depth(m.vertices, m.faces, INTR, _camera_pose())
    noise = NoiseModel(lateral_px=0.0, quantise=False, edge_dropout=0.0, random_dropout=0.0)
    rng = np.random.default_rng(0)
    samples = np.stack([apply_noise(depth, fid, m.face_normals, _camera_pose(), INTR, noise, rng)
                        for _ in range(10)])
    assert np.all(samples > 0)
    assert samples.std() == pytest.approx(float(axial_sigma(np.array(2.5))), rel=0.05)


def test_range_limits_and_quantisation():
    rng = np.random.default_rng(1)
    near = _wall(0.3)
    d, f = render_depth(near.vertices, near.faces, INTR, _camera_pose())
    assert np.all(apply_noise(d, f, near.face_normals, _camera_pose(), INTR, NoiseModel(), rng) == 0)
    far = _wall(3.0)
    d, f = render_depth(far.vertices, far.faces, INTR, _camera_pose())
    noise = NoiseModel(axial=False, lateral_px=0.0, edge_dropout=0.0, random_dropout=0.0)
    q = apply_noise(d, f, far.face_normals, _camera_pose(), INTR, noise, rng)
    fb = noise.sensor_f * noise.baseline
    disparity = fb / q[q > 0] * noise.subpixel
    np.testing.assert_allclose(disparity, np.round(disparity), atol=1e-3)


def test_grazing_angles_drop_out():
    # a floor seen almost edge-on loses its far part, its near part (< 70 degrees) stays
    floor = trimesh.creation.box([6, 0.01, 40])
    floor.apply_translation([0, 0.5, 20])
    floor = floor.subdivide_to_size(1.0)
    d, f = render_depth(floor.vertices, floor.faces, INTR, _camera_pose(), far=50.0)
    noise = NoiseModel(axial=False, lateral_px=0.0, quantise=False, edge_dropout=0.0,
                       random_dropout=0.0, max_depth=100.0)
    out = apply_noise(d, f, floor.face_normals, _camera_pose(), INTR, noise, np.random.default_rng(2))
    seen = d > 0
    # along the optical axis the incidence angle is atan(z / 0.5): > 88 degrees beyond ~14 m
    grazing = seen & (d > 0.5 / np.tan(np.radians(90 - 88)))
    frontal = seen & (d < 0.5 / np.tan(np.radians(90 - 70)))
    assert grazing.any() and np.all(out[grazing] == 0)
    assert frontal.any() and np.all(out[frontal] > 0)


def test_tsdf_fusion_recovers_a_plane_and_keeps_unobserved_space():
    m = _wall(2.0)
    depth, _ = render_depth(m.vertices, m.faces, INTR, _camera_pose())
    vol = TSDFVolume.create([-0.5, -0.4, 1.0], [0.5, 0.4, 3.0], 0.04)
    vol.integrate(depth, INTR, _camera_pose())
    verts, faces = vol.extract_mesh()
    assert len(faces) > 0
    np.testing.assert_allclose(verts[:, 2], 2.0, atol=0.02)
    # far behind the surface (beyond the truncation) nothing was observed
    tsdf, weight = vol.sample(np.array([[0.0, 0.0, 2.5], [0.0, 0.0, 1.5]]))
    assert weight[0] == 0 and weight[1] > 0 and tsdf[1] == pytest.approx(1.0)
    # faces point towards the sensor (ScanNet orientation)
    tri = verts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.mean(n[:, 2] < 0) > 0.99


def _boxes(n: int, rng: np.random.Generator) -> list:
    return [("03001627", trimesh.creation.box(rng.uniform(0.3, 0.9, 3)), "fresh") for _ in range(n)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_layout_places_objects_on_the_floor_without_overlap(seed):
    rng = np.random.default_rng(seed)
    room = layout_room(_boxes(10, rng), rng, RoomConfig())
    sx, sy, _ = room.size
    assert len(room.objects) >= 6
    polys = []
    for obj in room.objects:
        corners = obj.box.corners()
        assert corners[:, 2].min() == pytest.approx(0.0, abs=1e-9)  # standing on the floor
        assert corners[:, 0].min() >= 0 and corners[:, 0].max() <= sx
        assert corners[:, 1].min() >= 0 and corners[:, 1].max() <= sy
        np.testing.assert_allclose(obj.box.rotation[:, 1], [0, 0, 1], atol=1e-12)  # box up = Z
        polys.append(_footprint(obj.box.center[:2], obj.box.extents[[0, 2]] / 2, obj.yaw))
    for i in range(len(polys)):
        for j in range(i):
            assert not _overlap(polys[i], polys[j])
    kinds = {o.placement for o in room.objects}
    assert "wall" in kinds


def test_layout_is_deterministic_and_labels_points():
    a = layout_room(_boxes(6, np.random.default_rng(5)), np.random.default_rng(9))
    b = layout_room(_boxes(6, np.random.default_rng(5)), np.random.default_rng(9))
    np.testing.assert_array_equal(a.vertices, b.vertices)
    pts = np.array([[1.0, 1.0, 0.0], [0.01, 1.0, 1.5], a.objects[0].box.center])
    lab = label_points(pts, a)
    assert lab[0] in (FLOOR, a.objects[0].index) and lab[1] == WALL and lab[2] == a.objects[0].index


def test_patch_dropout_drops_whole_cells_of_surface_and_nothing_else():
    m = _wall(2.0, size=4.0).subdivide_to_size(0.1)
    depth, fid = render_depth(m.vertices, m.faces, INTR, _camera_pose())
    clean = NoiseModel.none()
    rng = np.random.default_rng(3)
    assert absent_faces(m.vertices, m.faces, clean, rng) is None
    assert rng.random() == np.random.default_rng(3).random()  # no draw when off: streams unchanged
    noise = NoiseModel(axial=False, lateral_px=0.0, quantise=False, edge_dropout=0.0,
                       random_dropout=0.0, patch_dropout=0.4, patch_size=0.5)
    absent = absent_faces(m.vertices, m.faces, noise, np.random.default_rng(4))
    out = apply_noise(depth, fid, m.face_normals, _camera_pose(), INTR, noise, np.random.default_rng(5),
                      absent=absent)
    seen = fid >= 0
    # exactly the pixels of absent faces are lost, the others keep their depth
    assert np.array_equal(out[seen] == 0, absent[fid[seen]])
    np.testing.assert_allclose(out[seen & (out > 0)], 2.0, atol=1e-4)
    # faces are dropped by cell: every face of a cell shares its fate
    centroids = m.vertices[m.faces].mean(axis=1)
    offset = np.random.default_rng(4).uniform(0.0, 0.5, 3)
    cells = np.floor((centroids + offset) / 0.5).astype(np.int64)
    fate: dict = {}
    for c, a in zip(map(tuple, cells), absent, strict=True):
        assert fate.setdefault(c, a) == a
    assert 0.1 < np.mean(list(fate.values())) < 0.7  # 64 cells of the 4 m wall at p = 0.4
    with pytest.raises(ValueError, match="patch_dropout"):
        NoiseModel(patch_dropout=1.0)
