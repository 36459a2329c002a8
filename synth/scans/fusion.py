"""TSDF fusion of depth frames (Curless & Levoy 1996) and marching-cubes extraction.

The volume is an axis-aligned voxel grid in world coordinates (Z up). Each frame updates the
voxels whose projective signed distance `sdf = depth - z_cam` exceeds `-trunc`:
`tsdf = min(1, sdf / trunc)`, combined by a weighted running average (weight 1 per frame,
capped). Voxels never updated keep weight 0: that is the unobserved space (METHOD.md 8).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from synth.scans.sensor import Intrinsics


@dataclass
class TSDFVolume:
    """A TSDF volume: `tsdf` and `weight` are (nx, ny, nz) float32, voxel centres at
    `origin + (index + 0.5) * voxel_size`."""

    origin: np.ndarray  # (3,) world position of the grid corner
    voxel_size: float
    tsdf: np.ndarray
    weight: np.ndarray
    trunc_voxels: float = 5.0
    max_weight: float = 64.0

    @classmethod
    def create(cls, lower: np.ndarray, upper: np.ndarray, voxel_size: float,
               trunc_voxels: float = 5.0) -> TSDFVolume:
        """Returns an empty volume covering the world box [lower, upper] (3,) each."""
        if voxel_size <= 0:
            raise ValueError(f"TSDFVolume: voxel_size must be > 0, got {voxel_size}")
        lower, upper = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
        if np.any(upper <= lower):
            raise ValueError(f"TSDFVolume: upper {upper} must exceed lower {lower}")
        dims = np.ceil((upper - lower) / voxel_size).astype(int)
        return cls(origin=lower, voxel_size=float(voxel_size),
                   tsdf=np.ones(dims, np.float32), weight=np.zeros(dims, np.float32),
                   trunc_voxels=float(trunc_voxels))

    @property
    def trunc(self) -> float:
        """Truncation distance in metres."""
        return self.trunc_voxels * self.voxel_size

    def _axes(self) -> list[np.ndarray]:
        return [(self.origin[a] + (np.arange(n) + 0.5) * self.voxel_size).astype(np.float32)
                for a, n in enumerate(self.tsdf.shape)]

    def _frustum_slices(self, depth: np.ndarray, intr: Intrinsics, pose: np.ndarray) -> tuple[slice, ...] | None:
        """Returns the index box of the voxels one frame can update (None: no valid depth).

        A voxel is updated only if it projects into the image in front of the camera with
        z < max(depth) + trunc, so the axis-aligned box of the camera centre and the four image
        corners at that depth holds every such voxel centre; the rest of the volume is skipped.
        """
        valid = depth[depth > 0]
        if valid.size == 0:
            return None
        zmax = float(valid.max()) + self.trunc
        u = np.array([-0.5, intr.width - 0.5, -0.5, intr.width - 0.5])
        v = np.array([-0.5, -0.5, intr.height - 0.5, intr.height - 0.5])
        corners = np.stack([(u - intr.cx) / intr.fx * zmax, (v - intr.cy) / intr.fy * zmax,
                            np.full(4, zmax)], axis=1)
        pts = np.vstack([corners @ pose[:3, :3].T + pose[:3, 3], pose[:3, 3]])
        lo = np.floor((pts.min(axis=0) - self.origin) / self.voxel_size - 0.5).astype(int) - 1
        hi = np.ceil((pts.max(axis=0) - self.origin) / self.voxel_size - 0.5).astype(int) + 2
        shape = np.array(self.tsdf.shape)
        lo, hi = np.clip(lo, 0, shape), np.clip(hi, 0, shape)
        if np.any(hi <= lo):
            return None
        return tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))

    def integrate(self, depth: np.ndarray, intr: Intrinsics, pose: np.ndarray) -> None:
        """Fuses one depth map (H, W) float32 (0 = missing), seen from `pose` (4, 4) cam->world."""
        box = self._frustum_slices(depth, intr, pose)
        if box is None:
            return
        rot = pose[:3, :3].astype(np.float32)
        t = pose[:3, 3].astype(np.float32)
        ax = [a[sl] for a, sl in zip(self._axes(), box, strict=True)]

        # camera coordinates are separable in the grid axes: c = R^T (p - t)
        def cam(c: int) -> np.ndarray:
            a = (ax[0] - t[0]) * rot[0, c]
            b = (ax[1] - t[1]) * rot[1, c]
            d = (ax[2] - t[2]) * rot[2, c]
            return (a[:, None, None] + b[None, :, None] + d[None, None, :]).ravel()

        zc = cam(2)
        front = np.flatnonzero(zc > 0.1)
        zf = zc[front]
        u = np.rint(intr.fx * cam(0)[front] / zf + intr.cx)
        v = np.rint(intr.fy * cam(1)[front] / zf + intr.cy)
        inimg = (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
        idx = front[inimg]
        zf = zf[inimg]
        d = depth[v[inimg].astype(np.int64), u[inimg].astype(np.int64)]
        sdf = d - zf
        upd = (d > 0) & (sdf > -self.trunc)
        idx, sdf = idx[upd], sdf[upd]
        val = np.minimum(1.0, sdf / self.trunc).astype(np.float32)
        sub = tuple(sl.stop - sl.start for sl in box)
        idx = np.unravel_index(idx, sub)
        idx = tuple(i + sl.start for i, sl in zip(idx, box, strict=True))
        w_old = self.weight[idx]
        self.tsdf[idx] = (self.tsdf[idx] * w_old + val) / (w_old + 1.0)
        self.weight[idx] = np.minimum(w_old + 1.0, self.max_weight)

    def extract_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """Returns the zero-level surface as vertices (V, 3) float32 world and faces (F, 3) int32.

        Marching cubes runs only where all 8 corners were observed, so no surface is invented
        at the boundary of the unobserved space.
        """
        from skimage.measure import marching_cubes

        observed = self.weight > 0
        if not observed.any() or self.tsdf[observed].min() > 0 or self.tsdf[observed].max() < 0:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
        # a cube is valid only if all 8 corners are observed
        m = observed
        cube_ok = (m[:-1, :-1, :-1] & m[1:, :-1, :-1] & m[:-1, 1:, :-1] & m[:-1, :-1, 1:]
                   & m[1:, 1:, :-1] & m[1:, :-1, 1:] & m[:-1, 1:, 1:] & m[1:, 1:, 1:])
        mask = np.zeros_like(m)
        mask[:-1, :-1, :-1] = cube_ok
        verts, faces, _, _ = marching_cubes(self.tsdf, level=0.0, mask=mask,
                                            allow_degenerate=False)
        verts = (verts + 0.5) * self.voxel_size + self.origin
        # skimage's winding makes normals point towards increasing values, i.e. into free
        # space (towards the sensor), as ScanNet meshes are oriented
        return verts.astype(np.float32), faces.astype(np.int32)

    def sample(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Returns (tsdf, weight) at world points (N, 3) by nearest voxel; outside: (1, 0)."""
        idx = np.floor((np.asarray(points) - self.origin) / self.voxel_size).astype(np.int64)
        shape = np.array(self.tsdf.shape)
        inside = np.all((idx >= 0) & (idx < shape), axis=1)
        tsdf = np.ones(len(idx), np.float32)
        weight = np.zeros(len(idx), np.float32)
        ii = idx[inside]
        tsdf[inside] = self.tsdf[ii[:, 0], ii[:, 1], ii[:, 2]]
        weight[inside] = self.weight[ii[:, 0], ii[:, 1], ii[:, 2]]
        return tsdf, weight
