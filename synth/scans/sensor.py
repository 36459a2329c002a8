"""Virtual structured-light depth camera: z-buffer rasterisation, sensor noise, trajectories.

Conventions: world is Z-up (ScanNet). Camera frame is OpenCV's (x right, y down, z
forward). A pose is the 4x4 camera-to-world matrix. Pixel (row i, column j) has its centre at
image coordinates (u, v) = (j, i), with u = fx * x / z + cx.

Rendering is a vectorised numpy rasteriser (triangles -> candidate pixels -> barycentric
test -> per-pixel minimum depth), measured much faster than `trimesh.ray` without embree (see
docs/benchmarks/scans.md).

Noise (METHOD.md section 8, Nguyen et al. 2012): axial sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 m,
lateral jitter of ~0.8 px, disparity quantisation of 1/8 px of a Kinect-like sensor (f = 480 px,
baseline 7.5 cm; quantised in depth, so independent of our render resolution), dropout at depth
edges and grazing angles, a small random dropout, and the 0.5-4 m range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics. The default is ScanNet's 640x480 / fx 572 depth camera halved."""

    width: int = 320
    height: int = 240
    fx: float = 286.0
    fy: float = 286.0
    cx: float = 159.5
    cy: float = 119.5

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise ValueError(f"Intrinsics: width/height must be >= 8, got {self.width}x{self.height}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"Intrinsics: fx/fy must be > 0, got {self.fx}, {self.fy}")


@dataclass(frozen=True)
class NoiseModel:
    """Parameters of the depth noise; `NoiseModel.none()` gives a perfect sensor."""

    axial: bool = True  # sigma_z(z) of Nguyen et al.
    lateral_px: float = 0.8  # std of the lateral pixel jitter
    quantise: bool = True  # disparity quantisation of the real sensor
    sensor_f: float = 480.0  # focal length (px) of the IR camera whose disparity is quantised
    baseline: float = 0.075  # metres
    subpixel: float = 8.0  # disparity resolution 1 / subpixel px
    edge_threshold: float = 0.04  # depth jump (m, + 2% of z) that marks a depth edge
    edge_dropout: float = 0.7  # probability of losing a depth-edge pixel
    grazing_deg: float = 75.0  # beyond this incidence angle pixels start to drop
    grazing_full_deg: float = 87.0  # ... and all are lost at this angle
    random_dropout: float = 0.01
    min_depth: float = 0.5
    max_depth: float = 4.0
    # materials a structured-light sensor never reads (dark, shiny, glass): this share of the
    # `patch_size` cells of space returns no depth in any frame, leaving holes in the fused mesh
    patch_dropout: float = 0.0
    patch_size: float = 0.15  # metres

    def __post_init__(self) -> None:
        if not 0.0 <= self.patch_dropout < 1.0:
            raise ValueError(f"NoiseModel: patch_dropout must lie in [0, 1), got {self.patch_dropout}")
        if self.patch_size <= 0:
            raise ValueError(f"NoiseModel: patch_size must be > 0, got {self.patch_size}")

    @staticmethod
    def none() -> NoiseModel:
        """A noiseless sensor with the same range limits (for tests and references)."""
        return NoiseModel(axial=False, lateral_px=0.0, quantise=False, edge_dropout=0.0,
                          grazing_deg=90.0, grazing_full_deg=90.0, random_dropout=0.0)


def absent_faces(vertices: np.ndarray, faces: np.ndarray, noise: NoiseModel,
                 rng: np.random.Generator) -> np.ndarray | None:
    """Returns (F,) bool, the faces the sensor never reads (`NoiseModel.patch_dropout`), or None
    when it reads every material (no draw then, so such scenes keep their random stream).

    Space is cut into cells of `patch_size` (a random offset per scene); each cell is dropped with
    probability `patch_dropout`, and a face belongs to the cell of its centroid.
    """
    if noise.patch_dropout <= 0:
        return None
    offset = rng.uniform(0.0, noise.patch_size, 3)
    centroids = np.asarray(vertices, np.float64)[np.asarray(faces)].mean(axis=1)
    cells = np.floor((centroids + offset) / noise.patch_size).astype(np.int64)
    _, cell_of_face = np.unique(cells, axis=0, return_inverse=True)
    cell_of_face = cell_of_face.reshape(-1)
    dropped = rng.random(int(cell_of_face.max()) + 1 if len(cell_of_face) else 0) < noise.patch_dropout
    return dropped[cell_of_face]


def axial_sigma(z: np.ndarray) -> np.ndarray:
    """Returns the axial depth-noise std (m) at depth z (m), same shape as z."""
    return 0.0012 + 0.0019 * (z - 0.4) ** 2


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """Returns the 4x4 camera-to-world pose of a camera at `eye` (3,) looking at `target` (3,)."""
    eye = np.asarray(eye, dtype=np.float64)
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    norm = np.linalg.norm(forward)
    if norm < 1e-9:
        raise ValueError("look_at: target equals eye")
    forward /= norm
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-6:
        raise ValueError("look_at: viewing direction parallel to up")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, eye
    return pose


def render_depth(
    vertices: np.ndarray,
    faces: np.ndarray,
    intr: Intrinsics,
    pose: np.ndarray,
    near: float = 0.1,
    far: float = 6.0,
    chunk: int = 2_000_000,
    cull_back: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Returns the z-buffer depth (H, W) float32 (0 = no surface) and face ids (H, W) int32 (-1).

    vertices: (V, 3) world coordinates; faces: (F, 3) vertex indices; pose: (4, 4) camera to
    world. Triangles with a vertex closer than `near` are dropped rather than clipped (scene
    meshes are tessellated finely enough that this only affects surfaces nearer than the
    sensor's minimum range). `cull_back` skips faces seen from behind: the scene meshes
    are closed, outward-oriented solids plus inward-facing floor and walls.
    """
    h, w = intr.height, intr.width
    rot, t = pose[:3, :3], pose[:3, 3]
    vc = ((np.asarray(vertices, dtype=np.float64) - t) @ rot).astype(np.float32)  # (V, 3) camera
    tri = vc[faces]  # (F, 3, 3)
    z = tri[:, :, 2]  # (F, 3)
    keep = (z.min(axis=1) > near) & (z.min(axis=1) < far)
    if cull_back:
        # the camera sits at the origin: a face is seen from its front if n . v0 < 0
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        keep &= np.einsum("ij,ij->i", n, tri[:, 0]) < 0
    fid = np.flatnonzero(keep).astype(np.int32)
    tri, z = tri[keep], z[keep]
    u = intr.fx * tri[:, :, 0] / z + intr.cx  # (F, 3)
    v = intr.fy * tri[:, :, 1] / z + intr.cy
    j0 = np.clip(np.ceil(u.min(axis=1)), 0, w).astype(np.int32)
    j1 = np.clip(np.floor(u.max(axis=1)), -1, w - 1).astype(np.int32)
    i0 = np.clip(np.ceil(v.min(axis=1)), 0, h).astype(np.int32)
    i1 = np.clip(np.floor(v.max(axis=1)), -1, h - 1).astype(np.int32)
    bw, bh = j1 - j0 + 1, i1 - i0 + 1
    # screen-space affine map to barycentrics; drop degenerate (edge-on) triangles
    e1u, e1v = u[:, 1] - u[:, 0], v[:, 1] - v[:, 0]
    e2u, e2v = u[:, 2] - u[:, 0], v[:, 2] - v[:, 0]
    det = e1u * e2v - e2u * e1v
    ok = (bw > 0) & (bh > 0) & (np.abs(det) > 1e-9)
    sel = np.flatnonzero(ok)
    depth = np.full(h * w, np.inf, dtype=np.float32)
    face_ids = np.full(h * w, -1, dtype=np.int32)
    if sel.size == 0:
        return np.zeros((h, w), np.float32), face_ids.reshape(h, w)
    counts = (bw[sel] * bh[sel]).astype(np.int64)
    bounds = np.concatenate([[0], np.cumsum(counts)])
    # process triangles in chunks so the candidate arrays stay bounded
    start = 0
    while start < sel.size:
        stop = int(np.searchsorted(bounds, bounds[start] + chunk, side="right")) - 1
        stop = max(stop, start + 1)
        s = sel[start:stop]
        c = counts[start:stop]
        n = int(c.sum())
        owner = np.repeat(np.arange(s.size), c)  # (n,) local triangle of each candidate
        offs = np.arange(n, dtype=np.int64) - np.repeat(bounds[start:stop] - bounds[start], c)
        tw = bw[s][owner]
        jj = j0[s][owner] + (offs % tw).astype(np.int32)
        ii = i0[s][owner] + (offs // tw).astype(np.int32)
        tri_s = owner
        pu = jj - u[s, 0][tri_s]
        pv = ii - v[s, 0][tri_s]
        inv = 1.0 / det[s][tri_s]
        l1 = (pu * e2v[s][tri_s] - pv * e2u[s][tri_s]) * inv
        l2 = (pv * e1u[s][tri_s] - pu * e1v[s][tri_s]) * inv
        l0 = 1.0 - l1 - l2
        eps = -1e-5
        inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps)
        zs = z[s][tri_s[inside]]  # (m, 3)
        # perspective-correct depth: 1/z is affine in screen space
        iz = l0[inside] / zs[:, 0] + l1[inside] / zs[:, 1] + l2[inside] / zs[:, 2]
        dz = (1.0 / iz).astype(np.float32)
        pix = ii[inside].astype(np.int64) * w + jj[inside]
        np.minimum.at(depth, pix, dz)
        win = dz <= depth[pix]
        face_ids[pix[win]] = fid[s[tri_s[inside][win]]]
        start = stop
    depth[~np.isfinite(depth)] = 0.0
    return depth.reshape(h, w), face_ids.reshape(h, w)


def pixel_rays(intr: Intrinsics) -> np.ndarray:
    """Returns unit viewing rays (H, W, 3) in the camera frame for every pixel centre."""
    jj, ii = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    rays = np.stack([(jj - intr.cx) / intr.fx, (ii - intr.cy) / intr.fy,
                     np.ones_like(jj, dtype=np.float64)], axis=-1)
    return (rays / np.linalg.norm(rays, axis=-1, keepdims=True)).astype(np.float32)


def apply_noise(
    depth: np.ndarray,
    face_ids: np.ndarray,
    face_normals_world: np.ndarray,
    pose: np.ndarray,
    intr: Intrinsics,
    noise: NoiseModel,
    rng: np.random.Generator,
    rays: np.ndarray | None = None,
    absent: np.ndarray | None = None,
) -> np.ndarray:
    """Returns a noisy depth map (H, W) float32, 0 where the sensor gives no measurement.

    depth, face_ids: the clean z-buffer of `render_depth`; face_normals_world: (F, 3);
    absent: (F,) bool faces that return no depth (`absent_faces`), or None.
    """
    h, w = depth.shape
    valid = depth > 0
    if absent is not None:
        valid &= ~absent[np.maximum(face_ids, 0)]
    # grazing angles: incidence between the viewing ray and the surface normal
    if noise.grazing_deg < 90.0:
        rays = pixel_rays(intr) if rays is None else rays
        n_cam = face_normals_world[np.maximum(face_ids, 0)] @ pose[:3, :3]  # (H, W, 3)
        cos_inc = np.abs(np.einsum("hwc,hwc->hw", n_cam, rays))
        angle = np.degrees(np.arccos(np.clip(cos_inc, 0.0, 1.0)))
        p_drop = np.clip((angle - noise.grazing_deg) / max(noise.grazing_full_deg - noise.grazing_deg, 1e-6), 0, 1)
        valid &= rng.random((h, w)) >= p_drop
    # depth edges: a jump to a 4-neighbour (or to missing data) larger than the threshold
    if noise.edge_dropout > 0:
        pad = np.pad(depth, 1, mode="edge")
        jump = np.zeros_like(depth)
        for di, dj in ((0, 1), (2, 1), (1, 0), (1, 2)):
            nb = pad[di:di + h, dj:dj + w]
            jump = np.maximum(jump, np.where(nb > 0, np.abs(nb - depth), np.inf))
        edge = valid & (jump > noise.edge_threshold + 0.02 * depth)
        valid &= ~(edge & (rng.random((h, w)) < noise.edge_dropout))
    if noise.random_dropout > 0:
        valid &= rng.random((h, w)) >= noise.random_dropout
    out = np.where(valid, depth, 0.0).astype(np.float32)
    # lateral noise: each pixel reads the depth of a jittered neighbour
    if noise.lateral_px > 0:
        di = np.rint(rng.normal(0.0, noise.lateral_px, (h, w))).astype(np.int64)
        dj = np.rint(rng.normal(0.0, noise.lateral_px, (h, w))).astype(np.int64)
        ii = np.clip(np.arange(h)[:, None] + di, 0, h - 1)
        jj = np.clip(np.arange(w)[None, :] + dj, 0, w - 1)
        out = out[ii, jj]
    good = out > 0
    if noise.axial:
        out = np.where(good, out + rng.normal(0.0, 1.0, (h, w)) * axial_sigma(out), 0.0)
    if noise.quantise:
        fb = noise.sensor_f * noise.baseline
        disp = np.where(good, fb / np.maximum(out, 1e-6), 0.0)
        disp = np.round(disp * noise.subpixel) / noise.subpixel
        out = np.where(disp > 0, fb / np.maximum(disp, 1e-9), 0.0)
    out = np.where((out >= noise.min_depth) & (out <= noise.max_depth), out, 0.0)
    return out.astype(np.float32)


def perturb_pose(pose: np.ndarray, rng: np.random.Generator, trans_sigma: float, rot_sigma_deg: float) -> np.ndarray:
    """Returns `pose` (4, 4) with a random rigid error: translation std (m), rotation std (deg)."""
    if trans_sigma <= 0 and rot_sigma_deg <= 0:
        return pose.copy()
    axis_angle = np.radians(rot_sigma_deg) * rng.normal(size=3)
    theta = float(np.linalg.norm(axis_angle))
    r = np.eye(3)
    if theta > 1e-12:
        k = axis_angle / theta
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        r = np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx
    out = pose.copy()
    out[:3, :3] = r @ pose[:3, :3]
    out[:3, 3] = pose[:3, 3] + trans_sigma * rng.normal(size=3)
    return out


def room_trajectory(
    room_size: tuple[float, float],
    num_frames: int,
    rng: np.random.Generator,
    height_range: tuple[float, float] = (1.3, 1.6),
) -> np.ndarray:
    """Returns camera poses (num_frames, 4, 4) of a hand-held scan of a rectangular room.

    The operator walks a loop around the room centre (room spans [0, sx] x [0, sy], Z up) at
    1.3-1.6 m and looks outwards and slightly down towards the walls and the objects in front
    of them, with a few frames looking back across the room, as ScanNet operators do.
    """
    if num_frames < 1:
        raise ValueError(f"room_trajectory: num_frames must be >= 1, got {num_frames}")
    sx, sy = room_size
    cx, cy = sx / 2, sy / 2
    rx, ry = max(0.15 * sx, 0.1), max(0.15 * sy, 0.1)
    phase = rng.uniform(0, 2 * np.pi)
    poses = np.empty((num_frames, 4, 4))
    for f in range(num_frames):
        a = phase + 2 * np.pi * f / num_frames
        eye = np.array([cx + rx * np.cos(a), cy + ry * np.sin(a),
                        rng.uniform(*height_range)])
        # look direction: outwards, jittered; every third frame across the room
        look = a + rng.normal(0, 0.25) + (np.pi if f % 3 == 2 else 0.0)
        dist = rng.uniform(1.6, 2.4)
        target = np.array([eye[0] + dist * np.cos(look), eye[1] + dist * np.sin(look),
                           rng.uniform(0.2, 0.6)])
        target[0] = np.clip(target[0], 0.05, sx - 0.05)
        target[1] = np.clip(target[1], 0.05, sy - 0.05)
        poses[f] = look_at(eye, target)
    return poses
