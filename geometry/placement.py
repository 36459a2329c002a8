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
    to_unit = np.eye(4)
    to_unit[:3, :3] = np.diag(1.0 / extents)
    to_unit[:3, 3] = -center / extents
    return scan_box.matrix() @ to_unit


def apply_transform(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Returns (N, 3) points transformed by a (4, 4) affine matrix."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"`matrix` must have shape (4, 4), got {m.shape}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return pts @ m[:3, :3].T + m[:3, 3]
