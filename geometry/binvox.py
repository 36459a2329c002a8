"""binvox occupancy files: read and write (ShapeNet ``model_normalized.{solid,surface}.binvox``).

Format: an ASCII header (``#binvox 1``, ``dim D D D``, ``translate tx ty tz``, ``scale s``,
``data``) then run-length pairs of bytes (value, count 1..255). Voxels are stored with x
slowest, then z, then y fastest; the centre of voxel [i, j, k] ([x, y, z]) is
``((index + 0.5) / D) * scale + translate`` per axis.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cadret.atomic import atomic_write


class BinvoxError(ValueError):
    """A binvox file is malformed; the message names the file."""


@dataclass(frozen=True, eq=False)
class Binvox:
    """A binvox grid.

    Attributes:
        occupancy: (D, D, D) bool indexed [x, y, z].
        translate: (3,) float64 world position of the grid's min corner.
        scale: edge length of the whole (cubic) grid in world units.
    """

    occupancy: np.ndarray
    translate: np.ndarray
    scale: float

    def voxel_centers(self) -> np.ndarray:
        """Returns the (M, 3) world centres of the occupied voxels."""
        idx = np.argwhere(self.occupancy).astype(np.float64)  # (M, 3) [x, y, z]
        dims = np.asarray(self.occupancy.shape, dtype=np.float64)
        return (idx + 0.5) / dims * self.scale + self.translate


def read_binvox(path: str | os.PathLike) -> Binvox:
    """Returns the grid of a binvox file; raises BinvoxError naming the file when malformed."""
    p = Path(path)
    raw = p.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    lines = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0 or lines > 16:
            raise BinvoxError(f"{p}: binvox header has no 'data' line")
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        lines += 1
        if lines == 1:
            if not line.startswith("#binvox"):
                raise BinvoxError(f"{p}: not a binvox file (first line {line[:20]!r})")
            continue
        if line == "data":
            break
        parts = line.split()
        if parts:
            header[parts[0]] = parts[1:]
    try:
        dims = tuple(int(v) for v in header["dim"])
        translate = np.array([float(v) for v in header["translate"]], dtype=np.float64)
        scale = float(header["scale"][0])
    except (KeyError, ValueError, IndexError) as exc:
        raise BinvoxError(f"{p}: bad binvox header ({exc})") from exc
    if len(dims) != 3 or min(dims) < 1 or translate.shape != (3,):
        raise BinvoxError(f"{p}: bad binvox header dim={dims} translate={translate.tolist()}")
    body = np.frombuffer(raw, dtype=np.uint8, offset=pos)
    if body.size % 2:
        raise BinvoxError(f"{p}: run-length body has an odd number of bytes")
    values, counts = body[0::2], body[1::2].astype(np.int64)
    total = int(np.prod(dims))
    if int(counts.sum()) != total:
        raise BinvoxError(f"{p}: run lengths sum to {int(counts.sum())}, expected {total}")
    flat = np.repeat(values.astype(bool), counts)
    # stored order: x slowest, z, y fastest -> [x, z, y] -> [x, y, z]
    occ = flat.reshape(dims[0], dims[2], dims[1]).transpose(0, 2, 1)
    return Binvox(np.ascontiguousarray(occ), translate, scale)


def encode_binvox(occupancy: np.ndarray, translate=(0.0, 0.0, 0.0), scale: float = 1.0) -> bytes:
    """Returns the bytes of a binvox file for a (D, D, D) bool grid indexed [x, y, z]."""
    occ = np.asarray(occupancy)
    if occ.ndim != 3 or len(set(occ.shape)) != 1:
        raise ValueError(f"`occupancy` must have shape (D, D, D), got {occ.shape}")
    t = np.asarray(translate, dtype=np.float64)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError(f"`translate` must be 3 finite numbers, got {t.tolist()}")
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"`scale` must be > 0, got {scale!r}")
    d = occ.shape[0]
    flat = occ.astype(bool).transpose(0, 2, 1).reshape(-1).astype(np.uint8)
    # run boundaries, then split runs longer than 255
    change = np.flatnonzero(np.diff(flat)) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [flat.size]]))
    values = flat[starts]
    reps = (lengths + 254) // 255
    run_values = np.repeat(values, reps)
    run_counts = np.full(int(reps.sum()), 255, dtype=np.int64)
    last = np.cumsum(reps) - 1
    run_counts[last] = lengths - 255 * (reps - 1)
    body = np.stack([run_values, run_counts.astype(np.uint8)], axis=1).reshape(-1)
    header = (
        f"#binvox 1\ndim {d} {d} {d}\n"
        f"translate {float(t[0])!r} {float(t[1])!r} {float(t[2])!r}\n"
        f"scale {float(scale)!r}\ndata\n"
    ).encode("ascii")
    return header + body.tobytes()


def write_binvox(
    path: str | os.PathLike, occupancy: np.ndarray, translate=(0.0, 0.0, 0.0), scale: float = 1.0
) -> None:
    """Writes a (D, D, D) bool grid indexed [x, y, z] as a binvox file, atomically."""
    data = encode_binvox(occupancy, translate, scale)
    with atomic_write(path) as handle:
        handle.write(data)


def resample_binvox(grid: Binvox, box, spec) -> np.ndarray:
    """Returns the (R, R, R) bool resampling of a binvox into the box-filled grid of ``box``.

    A voxel of ours is occupied when it contains the centre of an occupied binvox voxel
    (a max-pool of the finer grid). Centres are first clipped into the box, because binvox
    marks every voxel its surface touches, so its centres overhang the mesh's box by up to half
    a binvox voxel and would otherwise fill the padding ring.

    Args:
        grid: the binvox grid (world = the mesh's coordinates).
        box: ``geometry.OrientedBox`` mapped onto the inner grid (usually the mesh's AABB).
        spec: ``geometry.GridSpec``.
    """
    from geometry.voxelize import occupancy_from_continuous

    coords = spec.to_continuous(box.world_to_box(grid.voxel_centers()), box.extents)
    coords = np.clip(coords, spec.padding, spec.resolution - spec.padding - 1e-9)
    return occupancy_from_continuous(coords, spec.resolution)  # clipped: no snapping needed
