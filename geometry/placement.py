"""The transform that places a normalised CAD into a scan box (docs/ARCHITECTURE.md)."""

from __future__ import annotations

from typing import Any

import numpy as np

from geometry.box import OrientedBox, _vector3, validate_extents


def placement(cad_center: Any, cad_extents: Any, scan_box: OrientedBox) -> np.ndarray:
    """Returns the (4, 4) float64 transform of normalised CAD coordinates into the scan box.

    ``scan_box.matrix() @ diag(1 / cad_extents) @ translate(-cad_center)``: the CAD's
    bounding box (centre ``cad_center``, full extents ``cad_extents``, CAD frame +Y up,
    -Z front) lands exactly on ``scan_box`` (anisotropic rescale, as the voxel grids do).
    """
    center = _vector3(cad_center, "cad_center")
    extents = validate_extents(cad_extents, "cad_extents")
    return placements(center[None], extents[None], scan_box)[0]


def placements(cad_centers: np.ndarray, cad_extents: np.ndarray, scan_box: OrientedBox) -> np.ndarray:
    """Returns the (K, 4, 4) transforms of K CADs (centres and extents (K, 3), extents > 0,
    not checked here) into one scan box: ``placement`` for many matches at once."""
    centers = np.asarray(cad_centers, dtype=np.float64).reshape(-1, 3)
    extents = np.asarray(cad_extents, dtype=np.float64).reshape(-1, 3)
    return scan_box.matrix() @ unit_box_matrices(centers, extents)


def unit_box_matrices(cad_centers: np.ndarray, cad_extents: np.ndarray) -> np.ndarray:
    """Returns the (..., 4, 4) float64 affine maps of each CAD box onto the unit box
    (``diag(1 / extents) @ translate(-center)``) of centres and extents (..., 3), extents > 0,
    not checked here.

    A placement is a scan box's matrix times this: ``box.matrix() @ unit_box_matrices(c, e)``.
    An index holds these per CAD (``CadIndex.unit_boxes``), so placing the matches of a query
    is one fancy index and one matrix product (service/query.py).
    """
    centers = np.asarray(cad_centers, dtype=np.float64)
    extents = np.asarray(cad_extents, dtype=np.float64)
    out = np.zeros((*centers.shape[:-1], 4, 4))
    inv = 1.0 / extents
    idx = np.arange(3)
    out[..., idx, idx] = inv
    out[..., :3, 3] = -centers * inv
    out[..., 3, 3] = 1.0
    return out


def apply_transform(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Returns (N, 3) points transformed by a (4, 4) affine matrix."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"`matrix` must have shape (4, 4), got {m.shape}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return pts @ m[:3, :3].T + m[:3, 3]
