"""What a scanner sees of a CAD: the surface voxels visible from a few camera directions.

A scan shows about half of an object's surface (docs/SCANS.md, completeness against the clean
instance); a CAD's grid is whole. ``partial_views`` gives a CAD grid's scan-like partial surfaces,
for training and for probes (docs/EXPERIMENTS.md, "partial views of the CADs").
"""

from __future__ import annotations

import numpy as np

VIEW_AZIMUTHS = (0.0, 90.0, 180.0, 270.0)
"""Camera azimuths of the views, degrees about +Y (``camera_ray``): the back, right, front and left sides."""

VIEW_SPREAD = 40.0
"""Each view is what cameras at its azimuth and +-this many degrees see together (a short sweep)."""

VIEW_ELEVATION = 30.0
"""Camera elevation above the horizon, degrees: a handheld scan looks down on furniture."""


def camera_ray(azimuth: float, elevation: float) -> np.ndarray:
    """Returns the unit direction from a camera at ``azimuth`` about +Y (0: on +Z, 90: on +X)
    and ``elevation`` (degrees) towards the grid centre."""
    a, e = np.radians(azimuth), np.radians(elevation)
    return -np.array([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])


def visible_from(shell: np.ndarray, ray: np.ndarray, pixel: float = 0.35, tolerance: float = 1.25) -> np.ndarray:
    """Returns the voxels of ``shell`` ((R, R, R) bool) an orthographic camera looking along
    ``ray`` sees: a z-buffer of pixels ``pixel`` voxels wide, each voxel splatted over 3 x 3 of
    them; a voxel is seen within ``tolerance`` voxels of the front of its own pixel.

    A splat just over one voxel wide leaves no pinholes in a surface seen face-on, and reaches
    few enough of its deeper neighbours on a slanted one that a box's sides seen at 40-60
    degrees stay whole (tests/geometry/test_visibility.py)."""
    shell = np.asarray(shell, dtype=bool)
    out = np.zeros_like(shell)
    p = np.argwhere(shell).astype(np.float64) + 0.5
    if len(p) == 0:
        return out
    d = np.asarray(ray, dtype=np.float64)
    d = d / np.linalg.norm(d)
    up = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(d, up)
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    iu, iv, depth = np.floor(p @ u / pixel).astype(np.int64), np.floor(p @ v / pixel).astype(np.int64), p @ d
    iu, iv = iu - iu.min() + 1, iv - iv.min() + 1
    width = int(iv.max()) + 2
    zbuf = np.full((int(iu.max()) + 2) * width, np.inf)
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            np.minimum.at(zbuf, (iu + du) * width + (iv + dv), depth)
    q = np.argwhere(shell)[depth <= zbuf[iu * width + iv] + tolerance]
    out[q[:, 0], q[:, 1], q[:, 2]] = True
    return out


def partial_views(shell: np.ndarray, azimuths=VIEW_AZIMUTHS, spread: float = VIEW_SPREAD,
                  elevation: float = VIEW_ELEVATION) -> np.ndarray:
    """Returns (V, R, R, R) bool: per azimuth, what cameras at it and at +-``spread`` degrees
    (``elevation`` above the horizon) see of the surface ``shell`` together."""
    views = []
    for az in azimuths:
        seen = np.zeros_like(np.asarray(shell, dtype=bool))
        for da in (-spread, 0.0, spread):
            seen |= visible_from(shell, camera_ray(az + da, elevation))
        views.append(seen)
    return np.stack(views)
