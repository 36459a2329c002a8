"""Crops of point sets and meshes to an oriented box (plus the padding margin), in the box frame."""

from __future__ import annotations

from typing import Any

import numpy as np

from geometry.box import OrientedBox
from geometry.grid import DEFAULT_GRID, GridSpec, VoxelGrid, scale_vector
from geometry.voxelize import voxel_indices


def _points(points: Any, name: str) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"`{name}` must have shape (N, 3), got {pts.shape}")
    return pts


def crop_points(
    points_world: np.ndarray, box: OrientedBox, spec: GridSpec = DEFAULT_GRID
) -> np.ndarray:
    """Returns the (M, 3) box-frame coordinates of the world points inside the padded box.

    The padded box is ``|p| < e / 2 + margin`` per axis with ``margin = e * P / (R - 2P)``,
    i.e. exactly the points that land in the ``R^3`` grid. Non-finite points are dropped.

    Args:
        points_world: (N, 3) points in world coordinates.
        box: the object's oriented box in world coordinates.
        spec: grid resolution and padding (they set the margin).
    """
    pts = _points(points_world, "points_world")
    local = (pts - box.center) @ box.rotation  # (N, 3)
    # index-space test, identical to the voxeliser's, so every kept point gets a voxel
    _, keep = voxel_indices(spec.to_continuous(local, box.extents), spec)
    return local[keep]


def voxelize_crop(
    points_world: np.ndarray, box: OrientedBox, spec: GridSpec = DEFAULT_GRID
) -> VoxelGrid:
    """Returns the occupancy of the world points inside the padded box (crop + voxelise).

    An empty crop gives an empty grid (``VoxelGrid.is_empty``), not an error. This is
    ``voxelize_points(crop_points(points_world, box, spec), box.extents, spec)`` in one pass
    over the points, with world -> voxel coordinates as one affine map instead of the box
    frame first and ``GridSpec.to_continuous`` after it. The two orders of floating-point
    operations differ by about 1e-13 voxel (more for a box far from the origin relative to
    its size), so the grids are equal except where a point lies within that rounding of a
    voxel boundary (or of an edge of the face band of ``voxel_indices``): such a point may
    land in the neighbouring voxel along that axis, or on the other side of the grid's outer
    face (in or out). tests/geometry/test_crop.py checks both halves exactly.
    """
    pts = _points(points_world, "points_world")
    # world -> continuous voxel coordinates as one affine map: (p - c) R diag(inner / e) + offset
    per_axis = spec.inner / box.extents  # (3,)
    linear = box.rotation * per_axis[None, :]  # (3, 3)
    offset = (-box.center @ box.rotation) * per_axis + spec.inner / 2.0 + spec.padding
    coords = pts @ linear  # (N, 3)
    coords += offset
    occ = np.zeros(spec.resolution**3, dtype=bool)
    flat, _ = voxel_indices(coords, spec)  # NaN rows drop out
    occ[flat] = True
    return VoxelGrid(occ.reshape(spec.shape), scale_vector(box.extents), box.extents)


CROP_SAMPLE_DENSITY = 2.0
"""Surface samples per crop-voxel face area of the training crops (synth/scans) and of mesh
queries: one density, so a served mesh crop looks like what the encoder was trained on."""


def crop_mesh_points(
    mesh: Any,
    box: OrientedBox,
    spec: GridSpec = DEFAULT_GRID,
    density: float = 4.0,
    seed: int = 0,
    max_samples: int | None = None,
) -> np.ndarray:
    """Returns (M, 3) box-frame surface samples of a mesh that lie inside the padded box.

    The surface is sampled area-weighted with about ``density`` samples per voxel face area
    (voxel size of this box and grid, geometric mean over the axes) over the part of the mesh
    whose triangles touch the padded box, plus those triangles' vertices. Deterministic for a
    given ``seed``.

    Args:
        mesh: anything with ``vertices`` (V, 3) and ``faces`` (F, 3), in world coordinates.
        box: the oriented box in world coordinates.
        spec: grid resolution and padding.
        density: samples per voxel-face area (> 0).
        seed: seed of the sampling generator.
        max_samples: ValueError when the surface needs more samples than this (its touching
            triangles are sampled whole: a huge triangle through a small box asks for billions).
    """
    if not (np.isfinite(density) and density > 0):
        raise ValueError(f"`density` must be > 0, got {density!r}")
    vertices = _points(mesh.vertices, "mesh.vertices")
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0:
        return np.zeros((0, 3))
    local = box.world_to_box(vertices)  # (V, 3)
    half = box.extents / 2.0 + spec.margin(box.extents)
    tris = local[faces]  # (F, 3, 3)
    # keep triangles whose bounding box overlaps the padded box
    overlap = np.all((tris.min(axis=1) <= half) & (tris.max(axis=1) >= -half), axis=1)
    tris = tris[overlap]
    if len(tris) == 0:
        return np.zeros((0, 3))
    areas = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    voxel = float(np.prod(spec.voxel_size(box.extents)) ** (1.0 / 3.0))
    wanted = density * areas.sum() / voxel**2 if voxel > 0 else np.inf
    if not np.isfinite(wanted) or (max_samples is not None and wanted > max_samples):
        raise ValueError(f"`mesh` needs {wanted:.3g} surface samples at this box's voxel size, more than "
                         f"{max_samples if max_samples is not None else 'a finite count'}")
    count = int(np.ceil(wanted))
    rng = np.random.default_rng(seed)
    samples = [tris.reshape(-1, 3)]
    if count > 0 and areas.sum() > 0:
        which = rng.choice(len(tris), size=count, p=areas / areas.sum())
        u, v = rng.random(count), rng.random(count)
        flip = u + v > 1.0
        u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
        t = tris[which]
        samples.append(t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0]))
    pts = np.concatenate(samples, axis=0)
    _, keep = voxel_indices(spec.to_continuous(pts, box.extents), spec)
    return pts[keep]
