"""Voxel cache: a CAD's 32^3 grid + scale + box, keyed by mesh content hash and GridSpec.

Entries live in ``<root>/<key[:2]>/<key>.npz`` (bit-packed occupancy, scale, centre,
extents). The key names everything the grid depends on: the mesh file's sha256, the grid
resolution and padding, the solid fill, and ``VOXEL_FORMAT`` (bumped whenever the
voxeliser's output changes), so a stale entry is never served.
"""

from __future__ import annotations

import io
import threading
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cadret.atomic import write_bytes_atomic

VOXEL_FORMAT = 1


@dataclass(frozen=True)
class CadVoxels:
    """A voxelised CAD.

    occupancy: (R, R, R) bool, indexed [x, y, z] in the CAD's box frame.
    scale: (3,) float32, extents / ||extents||.
    center: (3,) float64, the centre of the normalised mesh's axis-aligned bounding box.
    extents: (3,) float64, its full extents.
    """

    occupancy: np.ndarray
    scale: np.ndarray
    center: np.ndarray
    extents: np.ndarray


def voxel_key(mesh_sha256: str, spec) -> str:
    """Returns the cache key of a mesh (by content hash) voxelised with ``spec`` (GridSpec)."""
    return f"{mesh_sha256}-r{int(spec.resolution)}-p{int(spec.padding)}-solid-v{VOXEL_FORMAT}"


def voxelize_cad(mesh_path: Path | str, spec) -> CadVoxels:
    """Returns the voxels of one CAD mesh, exactly as training voxelises CADs.

    Raises ``geometry.MeshLoadError`` (naming the file) when the mesh cannot be read.
    """
    from geometry import load_mesh, mesh_box, voxelize_mesh

    mesh = load_mesh(mesh_path)
    box = mesh_box(mesh)  # the CAD's box: AABB of the normalised mesh (flat axes widened)
    grid = voxelize_mesh(mesh, spec=spec, solid=True, box=box)
    return CadVoxels(
        occupancy=np.asarray(grid.occupancy, dtype=bool),
        scale=np.asarray(grid.scale, dtype=np.float32),
        center=np.asarray(box.center, dtype=np.float64),
        extents=np.asarray(box.extents, dtype=np.float64),
    )


class VoxelCache:
    """On-disk voxel cache; thread-safe counters ``hits`` and ``misses``."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def path(self, key: str) -> Path:
        """Returns the file of ``key``."""
        return self.root / key[:2] / f"{key}.npz"

    def get(self, key: str) -> CadVoxels | None:
        """Returns the cached entry, or None when absent or unreadable (then it is recomputed)."""
        p = self.path(key)
        try:
            with np.load(p, allow_pickle=False) as z:
                r = int(z["resolution"])
                occ = np.unpackbits(z["occupancy"], count=r**3).astype(bool).reshape(r, r, r)
                out = CadVoxels(occ, z["scale"].astype(np.float32), z["center"], z["extents"])
        except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError):
            with self._lock:
                self.misses += 1
            return None
        with self._lock:
            self.hits += 1
        return out

    def put(self, key: str, voxels: CadVoxels) -> None:
        """Stores an entry atomically."""
        buf = io.BytesIO()
        occ = np.ascontiguousarray(voxels.occupancy, dtype=bool)
        np.savez(
            buf,
            resolution=np.int64(occ.shape[0]),
            occupancy=np.packbits(occ.reshape(-1)),
            scale=np.asarray(voxels.scale, dtype=np.float32),
            center=np.asarray(voxels.center, dtype=np.float64),
            extents=np.asarray(voxels.extents, dtype=np.float64),
        )
        write_bytes_atomic(self.path(key), buf.getvalue())

    def get_or_compute(self, key: str, mesh_path: Path | str, spec) -> CadVoxels:
        """Returns the cached voxels of ``key``, voxelising ``mesh_path`` on a miss."""
        hit = self.get(key)
        if hit is not None:
            return hit
        vox = voxelize_cad(mesh_path, spec)
        self.put(key, vox)
        return vox
