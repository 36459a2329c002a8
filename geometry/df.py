"""Scan2CAD / JointEmbedding binary grids (``.df`` distance fields, ``.sdf``, ``.vox``).

Layout (METHOD.md section 7): 3 uint32 dims (x, y, z), float32 voxel size, 16 float32
grid-to-world matrix (row-major in ``.df``, column-major in ``.vox``), then dims product
float32 values with x fastest.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_HEADER_BYTES = 3 * 4 + 4 + 16 * 4


class GridFileError(ValueError):
    """A binary grid file is malformed; the message names the file."""


@dataclass(frozen=True, eq=False)
class DistanceGrid:
    """A dense float grid.

    Attributes:
        data: (X, Y, Z) float32 values indexed [x, y, z].
        voxel_size: edge length of one voxel (world units).
        grid_to_world: (4, 4) float64 transform of voxel indices to world coordinates.
    """

    data: np.ndarray
    voxel_size: float
    grid_to_world: np.ndarray

    @property
    def dims(self) -> tuple[int, int, int]:
        """Grid dimensions (X, Y, Z)."""
        return tuple(int(d) for d in self.data.shape)  # type: ignore[return-value]

    def occupancy(self, threshold: float = 1.0) -> np.ndarray:
        """Returns the (X, Y, Z) bool grid of voxels with |value| <= ``threshold`` (in voxels)."""
        return np.abs(self.data) <= threshold


def read_grid(path: str | os.PathLike, column_major: bool | None = None) -> DistanceGrid:
    """Returns the grid of a ``.df`` / ``.sdf`` / ``.vox`` file.

    Args:
        path: the file.
        column_major: layout of the 4x4 matrix; None picks by suffix (``.vox`` column-major,
            others row-major).

    Raises:
        GridFileError: the file is shorter or longer than its header says.
    """
    p = Path(path)
    raw = p.read_bytes()
    if len(raw) < _HEADER_BYTES:
        raise GridFileError(f"{p}: {len(raw)} bytes, shorter than the {_HEADER_BYTES}-byte header")
    dims = np.frombuffer(raw, dtype="<u4", count=3, offset=0).astype(np.int64)
    voxel_size = float(np.frombuffer(raw, dtype="<f4", count=1, offset=12)[0])
    matrix = np.frombuffer(raw, dtype="<f4", count=16, offset=16).astype(np.float64).reshape(4, 4)
    if column_major is None:
        column_major = p.suffix.lower() == ".vox"
    if column_major:
        matrix = matrix.T
    n = int(np.prod(dims))
    body = len(raw) - _HEADER_BYTES
    if np.any(dims <= 0) or body != 4 * n:
        raise GridFileError(
            f"{p}: header dims {dims.tolist()} need {4 * n} data bytes, file has {body}"
        )
    values = np.frombuffer(raw, dtype="<f4", count=n, offset=_HEADER_BYTES)
    # x fastest: stored as [z][y][x]
    data = values.reshape(int(dims[2]), int(dims[1]), int(dims[0])).transpose(2, 1, 0)
    return DistanceGrid(np.ascontiguousarray(data), voxel_size, matrix)


def read_df(path: str | os.PathLike) -> DistanceGrid:
    """Returns the grid of a ``.df`` distance field (row-major grid-to-world)."""
    return read_grid(path, column_major=False)
