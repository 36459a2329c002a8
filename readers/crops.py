"""Scan crop files ``<scans>/crops/<split>.npz`` (docs/ARCHITECTURE.md, "Scan crops on disk").

Arrays for N objects at resolution R:
``occupancy`` (N, R^3/8) uint8 bit-packed (``np.packbits`` of the C-order [x, y, z] grid),
``mask`` (N, R^3/8) uint8 bit-packed observed space, ``scale`` (N, 3) float32,
``box_center`` (N, 3), ``box_extents`` (N, 3), ``box_rotation`` (N, 3, 3) float64,
``category`` (N,) synset str, ``object_key`` (N,) str ``"<scene>:<index>"``, ``resolution`` ().
There are no CAD ids in a crop file: training data cannot reach associations.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadret.atomic import atomic_write
from geometry.box import OrientedBox
from geometry.grid import VoxelGrid

FIELDS = (
    "occupancy",
    "mask",
    "scale",
    "box_center",
    "box_extents",
    "box_rotation",
    "category",
    "object_key",
    "resolution",
)


class CropFileError(ValueError):
    """A crop file is missing a field or has inconsistent shapes; the message names the file."""


def _pack(grids: Any, name: str, n: int | None) -> tuple[np.ndarray, int]:
    """Returns ((N, R^3/8) uint8, R) from (N, R, R, R) bool grids or already packed rows."""
    arr = np.asarray(grids)
    if arr.ndim == 4:
        if arr.shape[1] != arr.shape[2] or arr.shape[2] != arr.shape[3]:
            raise ValueError(f"`{name}` must have shape (N, R, R, R), got {arr.shape}")
        if n is not None and arr.shape[0] != n:
            raise ValueError(f"`{name}` has {arr.shape[0]} rows, expected {n}")
        res = int(arr.shape[1])
        packed = np.packbits(arr.astype(bool).reshape(arr.shape[0], res**3), axis=1)
        return packed, res
    raise ValueError(f"`{name}` must be (N, R, R, R) bool grids, got shape {arr.shape}")


def encode_crops(
    *,
    occupancy: np.ndarray,
    mask: np.ndarray,
    scale: np.ndarray,
    boxes: Sequence[OrientedBox],
    category: Sequence[str],
    object_key: Sequence[str],
) -> bytes:
    """Returns the .npz bytes of a crop file (the arguments as in ``write_crops``)."""
    n = len(boxes)
    occ_packed, res = _pack(occupancy, "occupancy", n)
    mask_packed, mask_res = _pack(mask, "mask", n)
    if mask_res != res:
        raise ValueError(f"`mask` resolution {mask_res} differs from `occupancy` resolution {res}")
    scale_arr = np.asarray(scale, dtype=np.float32).reshape(-1, 3) if n else np.zeros((0, 3), np.float32)
    if scale_arr.shape != (n, 3) or not np.all(np.isfinite(scale_arr)):
        raise ValueError(f"`scale` must be ({n}, 3) finite, got {np.shape(scale)}")
    cats = np.asarray([str(c) for c in category], dtype=str)
    keys = np.asarray([str(k) for k in object_key], dtype=str)
    if cats.shape != (n,):
        raise ValueError(f"`category` must have {n} entries, got {cats.shape}")
    if keys.shape != (n,):
        raise ValueError(f"`object_key` must have {n} entries, got {keys.shape}")
    if len(set(keys.tolist())) != n:
        raise ValueError("`object_key` entries must be unique")
    buffer = io.BytesIO()
    np.savez_compressed(
        buffer,
        occupancy=occ_packed,
        mask=mask_packed,
        scale=scale_arr,
        box_center=np.asarray([b.center for b in boxes], dtype=np.float64).reshape(n, 3),
        box_extents=np.asarray([b.extents for b in boxes], dtype=np.float64).reshape(n, 3),
        box_rotation=np.asarray([b.rotation for b in boxes], dtype=np.float64).reshape(n, 3, 3),
        category=cats,
        object_key=keys,
        resolution=np.int64(res),
    )
    return buffer.getvalue()


def write_crops(
    path: str | os.PathLike,
    *,
    occupancy: np.ndarray,
    mask: np.ndarray,
    scale: np.ndarray,
    boxes: Sequence[OrientedBox],
    category: Sequence[str],
    object_key: Sequence[str],
) -> None:
    """Writes a crop file atomically (temporary file + fsync + rename).

    Args:
        path: the ``.npz`` to write (parent folders are created).
        occupancy: (N, R, R, R) bool scan occupancy in the box frame.
        mask: (N, R, R, R) bool observed space (True = seen by the sensor).
        scale: (N, 3) unit-norm scale vectors.
        boxes: N oriented boxes in world (scene) coordinates.
        category: N synset ids.
        object_key: N unique keys ``"<scene>:<index>"``.
    """
    data = encode_crops(
        occupancy=occupancy,
        mask=mask,
        scale=scale,
        boxes=boxes,
        category=category,
        object_key=object_key,
    )
    with atomic_write(path) as handle:
        handle.write(data)


@dataclass(frozen=True, eq=False)
class ScanCrops:
    """The content of a crop file; grids stay bit-packed until asked for.

    Attributes:
        occupancy_packed: (N, R^3/8) uint8.
        mask_packed: (N, R^3/8) uint8.
        scale: (N, 3) float32.
        box_center: (N, 3) float64.
        box_extents: (N, 3) float64.
        box_rotation: (N, 3, 3) float64.
        category: (N,) str synset ids.
        object_key: (N,) str ``"<scene>:<index>"``.
        resolution: R.
    """

    occupancy_packed: np.ndarray
    mask_packed: np.ndarray
    scale: np.ndarray
    box_center: np.ndarray
    box_extents: np.ndarray
    box_rotation: np.ndarray
    category: np.ndarray
    object_key: np.ndarray
    resolution: int

    def __len__(self) -> int:
        return int(self.scale.shape[0])

    def _unpack(self, packed: np.ndarray, indices: Any) -> np.ndarray:
        r = self.resolution
        rows = packed if indices is None else packed[np.asarray(indices)]
        rows = np.atleast_2d(rows)
        flat = np.unpackbits(rows, axis=1, count=r**3).astype(bool)
        return flat.reshape(-1, r, r, r)

    def occupancy(self, indices: Any = None) -> np.ndarray:
        """Returns (N or len(indices), R, R, R) bool occupancy grids."""
        return self._unpack(self.occupancy_packed, indices)

    def mask(self, indices: Any = None) -> np.ndarray:
        """Returns (N or len(indices), R, R, R) bool observed-space masks."""
        return self._unpack(self.mask_packed, indices)

    def box(self, i: int) -> OrientedBox:
        """Returns the world box of object ``i``."""
        return OrientedBox(self.box_center[i], self.box_extents[i], self.box_rotation[i])

    def boxes(self) -> list[OrientedBox]:
        """Returns the N world boxes."""
        return [self.box(i) for i in range(len(self))]

    def voxel_grid(self, i: int) -> VoxelGrid:
        """Returns object ``i`` as a VoxelGrid (occupancy, scale, extents)."""
        return VoxelGrid(self.occupancy([i])[0], self.scale[i], self.box_extents[i])

    def index(self, object_key: str) -> int:
        """Returns the row of ``object_key``; raises KeyError when absent."""
        hits = np.flatnonzero(self.object_key == object_key)
        if len(hits) == 0:
            raise KeyError(object_key)
        return int(hits[0])

    def scenes(self) -> list[str]:
        """Returns the sorted scene ids (the part of ``object_key`` before ':')."""
        return sorted({str(k).rsplit(":", 1)[0] for k in self.object_key})


def read_crops(path: str | os.PathLike) -> ScanCrops:
    """Returns the crops of a crop file.

    Raises:
        FileNotFoundError: no such file.
        CropFileError: a field is missing or the shapes disagree (names the file and field).
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no crop file {p}")
    try:
        with np.load(p, allow_pickle=False) as data:
            missing = [f for f in FIELDS if f not in data.files]
            if missing:
                raise CropFileError(f"crop file {p} lacks the fields {missing}")
            arrays = {f: data[f] for f in FIELDS}
    except CropFileError:
        raise
    except Exception as exc:
        raise CropFileError(f"cannot read crop file {p}: {type(exc).__name__}: {exc}") from exc
    res = int(arrays["resolution"])
    n = arrays["scale"].shape[0]
    expected = {
        "occupancy": (n, (res**3 + 7) // 8),
        "mask": (n, (res**3 + 7) // 8),
        "scale": (n, 3),
        "box_center": (n, 3),
        "box_extents": (n, 3),
        "box_rotation": (n, 3, 3),
        "category": (n,),
        "object_key": (n,),
    }
    for field, shape in expected.items():
        if arrays[field].shape != shape:
            raise CropFileError(
                f"crop file {p}: `{field}` has shape {arrays[field].shape}, expected {shape}"
            )
    return ScanCrops(
        occupancy_packed=arrays["occupancy"].astype(np.uint8, copy=False),
        mask_packed=arrays["mask"].astype(np.uint8, copy=False),
        scale=arrays["scale"].astype(np.float32, copy=False),
        box_center=arrays["box_center"].astype(np.float64, copy=False),
        box_extents=arrays["box_extents"].astype(np.float64, copy=False),
        box_rotation=arrays["box_rotation"].astype(np.float64, copy=False),
        category=arrays["category"].astype(str),
        object_key=arrays["object_key"].astype(str),
        resolution=res,
    )
