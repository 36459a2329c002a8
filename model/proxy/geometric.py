"""F_geo: masked IoU of scan and CAD occupancy over the scan's observed space (METHOD.md 5.2).

With the box-filled normalisation (docs/ARCHITECTURE.md) every grid already fills its own
box, so comparing a CAD grid with a scan grid voxel by voxel *is* comparing the CAD rescaled
anisotropically to the scan box's aspect: the rescaling is free. The proportions themselves
live in the scale vectors; ``scale_tau`` optionally multiplies the IoU by a Gaussian agreement
of the two scale vectors (a measured option, docs/PROXY.md).

All pairs at once are matrix products of the flattened binary grids, in chunks of scans:
``inter = (scan * mask) @ cad^T`` and ``union = |scan * mask| + mask @ cad^T - inter``.
"""

from __future__ import annotations

import numpy as np


def _flat(grids: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(grids)
    if arr.ndim == 4:
        arr = arr.reshape(arr.shape[0], -1)
    if arr.ndim != 2:
        raise ValueError(f"`{name}` must have shape (N, R, R, R) or (N, R^3), got {arr.shape}")
    if arr.dtype != np.bool_:
        raise ValueError(f"`{name}` must be bool, got {arr.dtype}")
    return arr


def scale_agreement(scan_scale: np.ndarray, cad_scale: np.ndarray, tau: float) -> np.ndarray:
    """Returns the (S, C) agreement ``exp(-||s_scan - s_cad||^2 / tau^2)`` of unit scale vectors."""
    a = np.asarray(scan_scale, dtype=np.float32)
    b = np.asarray(cad_scale, dtype=np.float32)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != 3 or b.shape[1] != 3:
        raise ValueError(f"scale vectors must have shape (N, 3), got {a.shape} and {b.shape}")
    if not tau > 0:
        raise ValueError(f"`scale_tau` must be > 0, got {tau}")
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T  # (S, C)
    return np.exp(-np.maximum(d2, 0.0) / (tau * tau)).astype(np.float32)


def masked_iou(
    scan_occupancy: np.ndarray,
    scan_mask: np.ndarray,
    cad_occupancy: np.ndarray,
    chunk: int = 512,
) -> np.ndarray:
    """Returns the (S, C) IoU of every scan with every CAD, counted inside each scan's mask.

    Args:
        scan_occupancy: (S, R, R, R) or (S, R^3) bool scan occupancy.
        scan_mask: same shape, bool observed space (seen free or surface voxels).
        cad_occupancy: (C, R, R, R) or (C, R^3) bool CAD occupancy (box-filled, same R).
        chunk: scans per matrix product (memory: chunk x R^3 float32).

    A pair whose union inside the mask is empty scores 0.
    """
    occ = _flat(scan_occupancy, "scan_occupancy")
    mask = _flat(scan_mask, "scan_mask")
    cad = _flat(cad_occupancy, "cad_occupancy")
    if occ.shape != mask.shape:
        raise ValueError(f"`scan_mask` shape {mask.shape} differs from `scan_occupancy` {occ.shape}")
    if cad.shape[1] != occ.shape[1]:
        raise ValueError(f"CAD grids have {cad.shape[1]} voxels, scans {occ.shape[1]}")
    if chunk < 1:
        raise ValueError(f"`chunk` must be >= 1, got {chunk}")
    cad_t = np.ascontiguousarray(cad.T, dtype=np.float32)  # (N, C)
    out = np.empty((occ.shape[0], cad.shape[0]), dtype=np.float32)
    for start in range(0, occ.shape[0], chunk):
        stop = min(start + chunk, occ.shape[0])
        m = mask[start:stop].astype(np.float32)  # (s, N)
        seen = (occ[start:stop] & mask[start:stop]).astype(np.float32)  # (s, N)
        inter = seen @ cad_t  # (s, C)
        union = seen.sum(axis=1, keepdims=True) + m @ cad_t - inter  # (s, C)
        out[start:stop] = np.where(union > 0, inter / np.maximum(union, 1.0), 0.0)
    return out


def geometric_similarity(
    scan_occupancy: np.ndarray,
    scan_mask: np.ndarray,
    scan_scale: np.ndarray,
    cad_occupancy: np.ndarray,
    cad_scale: np.ndarray,
    scale_tau: float | None = None,
    chunk: int = 512,
) -> np.ndarray:
    """Returns the (S, C) F_geo: masked IoU, times the scale agreement when ``scale_tau`` is set."""
    geo = masked_iou(scan_occupancy, scan_mask, cad_occupancy, chunk)
    if scale_tau is not None:
        geo *= scale_agreement(scan_scale, cad_scale, scale_tau)
    return geo
