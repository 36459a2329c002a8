"""The scan-like partial views of a CAD grid (geometry.visibility), against the faces of a box."""

import numpy as np
import pytest

from geometry.overlap import surface_shell
from geometry.visibility import camera_ray, partial_views, visible_from


def _box():
    g = np.zeros((32, 32, 32), bool)
    g[6:26, 4:20, 9:23] = True  # x 6..25, y 4..19, z 9..22
    return surface_shell(g)


def _faces(shell):
    idx = np.argwhere(shell)
    lo, hi = idx.min(0), idx.max(0)
    x, y, z = np.indices(shell.shape)
    return {"-x": shell & (x == lo[0]), "+x": shell & (x == hi[0]), "-y": shell & (y == lo[1]),
            "+y": shell & (y == hi[1]), "-z": shell & (z == lo[2]), "+z": shell & (z == hi[2])}


def test_a_camera_in_front_of_a_face_sees_that_face_and_nothing_behind_it():
    shell = _box()
    f = _faces(shell)
    for azimuth, near, far in ((0.0, "+z", "-z"), (90.0, "+x", "-x"), (180.0, "-z", "+z"), (270.0, "-x", "+x")):
        seen = visible_from(shell, camera_ray(azimuth, 0.0))
        assert (seen & f[near]).sum() == f[near].sum(), azimuth  # the whole facing side
        # the far face shows nowhere but where it meets the near side's rim (it is behind)
        assert not (seen & f[far]).any(), azimuth
        assert seen.sum() < 0.5 * shell.sum()


def test_a_view_is_the_faces_its_cameras_face_and_the_four_cover_all_but_the_bottom():
    """From azimuth 0 and +-40 degrees, 30 degrees up, a box shows its +Z, +X, -X and top
    faces: every voxel on them, none elsewhere (the back -Z and the bottom hidden)."""
    shell = _box()
    f = _faces(shell)
    views = partial_views(shell)
    assert views.shape == (4,) + shell.shape
    for view, sides in zip(views, (("+z", "+x", "-x"), ("+x", "-z", "+z"), ("-z", "-x", "+x"), ("-x", "+z", "-z")),
                           strict=True):
        expected = f["+y"].copy()
        for s in sides:
            expected |= f[s]
        np.testing.assert_array_equal(view, expected)
    np.testing.assert_array_equal(views.any(0), shell & ~(f["-y"] & ~(f["-x"] | f["+x"] | f["-z"] | f["+z"])))


def test_an_empty_grid_has_empty_views():
    assert not partial_views(np.zeros((8, 8, 8), bool)).any()


@pytest.mark.parametrize("elevation", [10.0, 60.0])
def test_views_are_subsets_of_the_shell(elevation):
    rng = np.random.default_rng(0)
    solid = rng.random((16, 16, 16)) < 0.3
    shell = surface_shell(solid)
    views = partial_views(shell, elevation=elevation)
    assert not (views & ~shell).any()
    assert views.any(axis=(1, 2, 3)).all()
