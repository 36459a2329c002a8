"""Point-set files: .npy / .npz (``points``) / text (.xyz, .txt, .pts, .csv) / point-only .ply."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

POINT_SUFFIXES = (".npy", ".npz", ".xyz", ".txt", ".pts", ".csv")


class PointLoadError(Exception):
    """A point file could not be read; the message names the file."""

    def __init__(self, path: str | os.PathLike, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"cannot load points {self.path}: {reason}")


def load_points(path: str | os.PathLike) -> np.ndarray:
    """Returns the (N, 3) float64 points of a point file (extra columns such as colours dropped).

    Raises:
        PointLoadError: missing file, unknown layout, fewer than 3 columns, no finite point.
    """
    p = Path(path)
    if not p.is_file():
        raise PointLoadError(p, "no such file")
    suffix = p.suffix.lower()
    try:
        if suffix == ".npy":
            pts = np.load(p, allow_pickle=False)
        elif suffix == ".npz":
            with np.load(p, allow_pickle=False) as data:
                if "points" not in data:
                    raise PointLoadError(p, f"no 'points' array (has {sorted(data.files)})")
                pts = data["points"]
        elif suffix == ".ply":
            import trimesh

            cloud = trimesh.load(str(p), process=False)
            pts = np.asarray(cloud.vertices)
        else:
            delimiter = "," if suffix == ".csv" else None
            pts = np.loadtxt(p, delimiter=delimiter, ndmin=2, comments="#")
    except PointLoadError:
        raise
    except Exception as exc:
        raise PointLoadError(p, f"{type(exc).__name__}: {exc}") from exc
    pts = np.asarray(pts, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise PointLoadError(p, f"expected an (N, >=3) array, got shape {pts.shape}")
    pts = pts[:, :3]
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        raise PointLoadError(p, "no finite point")
    return pts
