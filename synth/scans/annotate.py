"""Ground-truth associations: the database CADs most similar to each CLEAN scanned instance.

Scan2CAD annotators pick the most similar CAD, never an exact copy. We do the same with a
documented shape similarity between the clean instance (the mesh placed in the room, before
any scanning) and every database CAD of its category:

    sim(a, b) = IoU(solid_a, solid_b) * exp(-||scale_a - scale_b||^2 / (2 * SCALE_TAU^2))

where `solid` is the 32^3 box-filled solid occupancy (`geometry.voxelize_mesh`, the project's
one normalisation) and `scale` the unit-norm extents vector. The IoU compares shapes with the
proportions factored out; the Gaussian factor brings the proportions back (SCALE_TAU = 0.2: a
10% anisotropic stretch of one axis costs about 5%). All pairs of one category are one matrix
product of the flattened grids.
"""

from __future__ import annotations

import numpy as np

SCALE_TAU = 0.2
TOP_K = 3


def similarity_matrix(
    query_occ: np.ndarray, query_scale: np.ndarray, db_occ: np.ndarray, db_scale: np.ndarray
) -> np.ndarray:
    """Returns sim (Q, D) float32 between queries and database models.

    query_occ: (Q, R^3) bool/uint8 flattened solid grids; query_scale: (Q, 3) unit scales;
    db_occ: (D, R^3); db_scale: (D, 3).
    """
    q = np.asarray(query_occ, dtype=np.float32)
    d = np.asarray(db_occ, dtype=np.float32)
    if q.ndim != 2 or d.ndim != 2 or q.shape[1] != d.shape[1]:
        raise ValueError(f"similarity_matrix: occupancy shapes {q.shape} and {d.shape} differ")
    inter = q @ d.T  # (Q, D)
    union = q.sum(1)[:, None] + d.sum(1)[None, :] - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1.0), 0.0)
    ds = np.asarray(query_scale, np.float32)[:, None, :] - np.asarray(db_scale, np.float32)[None]
    agree = np.exp(-np.sum(ds * ds, axis=-1) / (2 * SCALE_TAU**2))
    return (iou * agree).astype(np.float32)


def rank_ground_truth(sim: np.ndarray, db_ids: list[str], k: int = TOP_K) -> list[list[tuple[str, float]]]:
    """Returns per query the top-k (cad_id, similarity), best first; ties by CAD id.

    sim: (Q, D) from `similarity_matrix`; db_ids: the D database ids.
    """
    if sim.shape[1] != len(db_ids):
        raise ValueError(f"rank_ground_truth: {sim.shape[1]} columns but {len(db_ids)} ids")
    ids = np.asarray(db_ids)
    out = []
    for row in sim:
        # lexsort: primary -sim, secondary id, so equal scores rank deterministically
        order = np.lexsort((ids, -row))[:k]
        out.append([(str(ids[i]), float(row[i])) for i in order])
    return out
