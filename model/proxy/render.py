"""Depth + normal composites of voxel objects from the paper's 5 views (METHOD.md 5.2).

What is rendered (one choice for scans and CADs alike, so the two can never disagree): the
*surface voxels* of the 32^3 occupancy grid (occupied voxels with an empty 6-neighbour; for a
scan shell that is every occupied voxel), placed at their centres in the box-filled frame
scaled by the object's unit-norm scale vector (so the object has its real proportions and a
bounding-box diagonal of 1, the ShapeNet normalisation). Each surface voxel carries a normal
from a principal-component fit of its surface neighbourhood (5^3 window, metric units), which
works for the thin, partial shells of scans as well as for the solid grids of CADs; it is
oriented towards the camera. Voxels are splatted as squares the size of one projected voxel
into an orthographic 128 x 128 z-buffer whose field of view holds the whole padded grid.

Composite per pixel: ``(1 - d) * (n / 6 + 0.5)``, d in [0, 1] the depth from the front of the
view volume, n the camera-frame normal; background 0. Views (azimuth, elevation) in degrees
follow the paper; azimuth 180 looks at the front (-Z) of the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

# (azimuth, elevation) in degrees, the paper's 5 views
VIEWS: tuple[tuple[float, float], ...] = ((180, 45), (180, -25), (90, 45), (225, 0), (135, -45))
# PCA neighbourhood half-width in voxels (window 2 * 2 + 1 = 5)
_NORMAL_RADIUS = 2


@dataclass(frozen=True)
class RenderConfig:
    """Renderer settings: image side, padding of the grid (voxels per side), views."""

    image_size: int = 128
    padding: int = 2
    views: tuple[tuple[float, float], ...] = VIEWS

    def __post_init__(self) -> None:
        if self.image_size < 8:
            raise ValueError(f"`image_size` must be >= 8, got {self.image_size}")
        if self.padding < 0:
            raise ValueError(f"`padding` must be >= 0, got {self.padding}")
        if not self.views:
            raise ValueError("`views` must name at least one (azimuth, elevation) pair")


def camera_axes(azimuth: float, elevation: float) -> np.ndarray:
    """Returns the (3, 3) camera frame rows (right, up, forward) in the object frame.

    The camera sits on the unit sphere at ``(sin az cos el, sin el, cos az cos el)`` and looks at
    the origin; +Y is the world up, so azimuth 180 views the front (-Z) face.
    """
    az, el = np.deg2rad(azimuth), np.deg2rad(elevation)
    position = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    forward = -position
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.stack([right, up, forward])


def _validate(occupancy: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    occ = np.asarray(occupancy)
    if occ.ndim != 3 or len(set(occ.shape)) != 1:
        raise ValueError(f"`occupancy` must have shape (R, R, R), got {occ.shape}")
    if occ.dtype != np.bool_:
        raise ValueError(f"`occupancy` must be bool, got {occ.dtype}")
    sc = np.asarray(scale, dtype=np.float64)
    if sc.shape != (3,) or not np.all(np.isfinite(sc)) or np.any(sc <= 0):
        raise ValueError(f"`scale` must be 3 finite positive numbers, got {np.asarray(scale).tolist()}")
    return occ, sc


def surface_points(
    occupancy: np.ndarray, scale: np.ndarray, padding: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Returns the surface voxels' centres, normals and voxel size in the scaled box frame.

    Args:
        occupancy: (R, R, R) bool grid, indexed [x, y, z].
        scale: (3,) unit-norm scale vector (the box's proportions).
        padding: grid padding P; the box fills the inner R - 2P voxels.

    Returns:
        centres (M, 3) float64, normals (M, 3) float64 unit length (sign arbitrary),
        voxel (3,) float64 voxel edge lengths.
    """
    occ, sc = _validate(occupancy, scale)
    res = occ.shape[0]
    inner = res - 2 * padding
    voxel = sc / inner  # (3,) metric voxel edge
    # surface: occupied with an empty 6-neighbour; the outside of the grid counts as empty
    eroded = ndimage.binary_erosion(occ, border_value=0)
    surf = occ & ~eroded
    idx = np.argwhere(surf)  # (M, 3)
    if len(idx) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), voxel
    centres = ((idx + 0.5 - padding) / inner - 0.5) * sc  # (M, 3)
    # local second moments of the surface in a (2r+1)^3 window, via box filters of coordinate
    # products; coordinates relative to the grid centre in metric units keep the values small
    w = surf.astype(np.float64)
    axes = [(np.arange(res) + 0.5 - res / 2) * voxel[a] for a in range(3)]
    grids = np.meshgrid(*axes, indexing="ij")
    size = 2 * _NORMAL_RADIUS + 1

    def box(field: np.ndarray) -> np.ndarray:
        return ndimage.uniform_filter(field, size=size, mode="constant")[surf]

    s0 = box(w)  # (M,)
    mean = np.stack([box(w * g) for g in grids], axis=1) / s0[:, None]  # (M, 3)
    cov = np.empty((len(idx), 3, 3))
    for a in range(3):
        for b in range(a, 3):
            c = box(w * grids[a] * grids[b]) / s0 - mean[:, a] * mean[:, b]
            cov[:, a, b] = c
            cov[:, b, a] = c
    # the smallest-variance direction of the neighbourhood is the normal; a tiny isotropic term
    # keeps isolated voxels well defined
    cov += np.eye(3) * 1e-12
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues
    normals = vecs[:, :, 0]  # (M, 3)
    return centres, normals, voxel


def render_views(
    occupancy: np.ndarray, scale: np.ndarray, config: RenderConfig = RenderConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """Returns the composites and coverage masks of one object from every view.

    Args:
        occupancy: (R, R, R) bool grid in the box frame.
        scale: (3,) unit-norm scale vector.
        config: image size, grid padding, views.

    Returns:
        composites (V, 3, H, W) float32 in [0, 2/3], 0 on the background;
        coverage (V, H, W) bool, the pixels the object covers.
    """
    centres, normals, voxel = surface_points(occupancy, scale, config.padding)
    res = np.asarray(occupancy).shape[0]
    size = config.image_size
    n_views = len(config.views)
    composites = np.zeros((n_views, 3, size, size), dtype=np.float32)
    coverage = np.zeros((n_views, size, size), dtype=bool)
    if len(centres) == 0:
        return composites, coverage
    # the padded grid has diagonal R / (R - 2P) (the box's is 1): half of it bounds every voxel
    half = 0.5 * res / (res - 2 * config.padding) + float(voxel.max())
    px_per_unit = size / (2.0 * half)
    # splat radius in pixels: half of the largest projected voxel edge, at least one pixel wide
    radius = int(np.ceil(0.5 * float(np.linalg.norm(voxel)) * px_per_unit - 0.5))
    offs = np.arange(-radius, radius + 1)
    du, dv = (a.reshape(-1) for a in np.meshgrid(offs, offs, indexing="ij"))  # (F,)
    for v, (az, el) in enumerate(config.views):
        axes = camera_axes(az, el)  # (3, 3) rows right, up, forward
        cam = centres @ axes.T  # (M, 3)
        ncam = normals @ axes.T  # (M, 3)
        ncam *= np.where(ncam[:, 2] > 0, -1.0, 1.0)[:, None]  # face the camera
        depth = np.clip((cam[:, 2] + half) / (2.0 * half), 0.0, 1.0)  # (M,)
        col = np.floor((cam[:, 0] + half) * px_per_unit).astype(np.int64)  # image x: right
        row = np.floor((half - cam[:, 1]) * px_per_unit).astype(np.int64)  # image y: down
        rows = (row[:, None] + dv[None, :]).reshape(-1)  # (M * F,)
        cols = (col[:, None] + du[None, :]).reshape(-1)
        point = np.repeat(np.arange(len(cam)), len(du))
        keep = (rows >= 0) & (rows < size) & (cols >= 0) & (cols < size)
        rows, cols, point = rows[keep], cols[keep], point[keep]
        pix = rows * size + cols
        # z-buffer: sort by (pixel, depth); the first entry of each pixel is the nearest
        order = np.lexsort((depth[point], pix))
        pix, point = pix[order], point[order]
        first = np.ones(len(pix), dtype=bool)
        first[1:] = pix[1:] != pix[:-1]
        pix, point = pix[first], point[first]
        shade = (1.0 - depth[point])[:, None] * (ncam[point] / 6.0 + 0.5)  # (Q, 3)
        flat = composites[v].reshape(3, -1)
        flat[:, pix] = shade.T
        coverage[v].reshape(-1)[pix] = True
    return composites, coverage
