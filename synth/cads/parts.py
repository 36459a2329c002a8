"""Closed-solid primitives for the procedural CAD generator.

Every primitive is a closed, consistently outward-oriented triangle mesh (each edge shared by
exactly two faces), so that solid voxelisation can fill it. Parts may overlap one another: the
model is the plain concatenation of its parts (no boolean union), as many ShapeNet models are.

Coordinates are metres in the ShapeNet v2 frame: +Y up, front towards -Z, x to the right.
Arrays: vertices ``(N, 3) float64``, faces ``(M, 3) int64`` (0-based).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

ArrayLike = Sequence[float] | np.ndarray

# face topology of a hexahedron whose corners are ordered
# (x-, y-, z-), (x+, y-, z-), (x+, y+, z-), (x-, y+, z-), then the same four at z+
_HEXA_FACES = np.array(
    [
        [0, 2, 1], [0, 3, 2],  # z- side
        [4, 5, 6], [4, 6, 7],  # z+ side
        [0, 1, 5], [0, 5, 4],  # y- side
        [3, 7, 6], [3, 6, 2],  # y+ side
        [0, 4, 7], [0, 7, 3],  # x- side
        [1, 2, 6], [1, 6, 5],  # x+ side
    ],
    dtype=np.int64,
)


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Returns the signed volume of a closed mesh (positive when faces point outwards)."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _outward(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Returns the part with faces flipped if they point inwards (negative volume)."""
    if signed_volume(vertices, faces) < 0:
        faces = faces[:, [0, 2, 1]]
    return vertices, faces


def rotation(axis: str, angle: float) -> np.ndarray:
    """Returns the (3, 3) rotation matrix of ``angle`` radians about the x, y or z axis."""
    c, s = np.cos(angle), np.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)
    if axis == "z":
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)
    raise ValueError(f"axis: expected 'x', 'y' or 'z', got {axis!r}")


def _frame(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Returns two unit vectors (3,) orthogonal to ``direction`` and to each other."""
    d = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


class Parts:
    """Accumulates closed-solid parts of one model; ``mesh()`` concatenates them."""

    def __init__(self) -> None:
        self.parts: list[tuple[np.ndarray, np.ndarray]] = []

    def __len__(self) -> int:
        return len(self.parts)

    def add(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        """Adds a closed part given as vertices (N, 3) and faces (M, 3); orients it outwards."""
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        self.parts.append(_outward(v, f))

    def extend(self, other: Parts) -> None:
        """Adds every part of ``other``."""
        self.parts.extend(other.parts)

    def transformed(self, matrix: np.ndarray | None = None, offset: ArrayLike = (0, 0, 0)) -> Parts:
        """Returns a copy with every vertex mapped to ``matrix @ v + offset`` (matrix (3, 3))."""
        out = Parts()
        m = np.eye(3) if matrix is None else np.asarray(matrix, dtype=np.float64)
        t = np.asarray(offset, dtype=np.float64)
        for v, f in self.parts:
            # a reflection (det < 0) flips orientation; add() re-orients
            out.add(v @ m.T + t, f)
        return out

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """Returns the concatenated model: vertices (N, 3) float64 and faces (M, 3) int64."""
        if not self.parts:
            raise ValueError("parts: a model needs at least one part")
        vs, fs, n = [], [], 0
        for v, f in self.parts:
            vs.append(v)
            fs.append(f + n)
            n += len(v)
        return np.concatenate(vs), np.concatenate(fs)

    # ----------------------------------------------------------------- primitives
    def hexa(self, corners: np.ndarray) -> None:
        """Adds a hexahedron from its 8 corners (8, 3) in the order of ``_HEXA_FACES``."""
        self.add(np.asarray(corners, dtype=np.float64), _HEXA_FACES)

    def box(self, center: ArrayLike, size: ArrayLike, rot: np.ndarray | None = None) -> None:
        """Adds a box of full ``size`` (3,) centred at ``center`` (3,), optionally rotated."""
        s = np.asarray(size, dtype=np.float64) / 2.0
        unit = np.array(
            [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
             [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=np.float64
        )
        v = unit * s
        if rot is not None:
            v = v @ np.asarray(rot).T
        self.hexa(v + np.asarray(center, dtype=np.float64))

    def box_between(self, lo: ArrayLike, hi: ArrayLike) -> None:
        """Adds the axis-aligned box with opposite corners ``lo`` and ``hi`` (3,)."""
        lo_, hi_ = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        self.box((lo_ + hi_) / 2, np.abs(hi_ - lo_))

    def frustum_box(self, y0: float, y1: float, bottom: ArrayLike, top: ArrayLike,
                    center_xz: ArrayLike = (0, 0), top_shift_xz: ArrayLike = (0, 0)) -> None:
        """Adds a tapered box: bottom (w, d) rectangle at y0, top (w, d) rectangle at y1.

        The bottom is centred at ``center_xz``; the top is offset from it by ``top_shift_xz``.
        """
        (bw, bd), (tw, td) = bottom, top
        cx, cz = center_xz
        sx, sz = top_shift_xz
        corners = []
        for side in (-1, 1):  # z- then z+
            corners += [
                (cx - bw / 2, y0, cz + side * bd / 2), (cx + bw / 2, y0, cz + side * bd / 2),
                (cx + sx + tw / 2, y1, cz + sz + side * td / 2),
                (cx + sx - tw / 2, y1, cz + sz + side * td / 2),
            ]
        self.hexa(np.array(corners, dtype=np.float64))

    def cylinder(self, p0: ArrayLike, p1: ArrayLike, r0: float, r1: float | None = None,
                 segments: int = 20) -> None:
        """Adds a capped cylinder (or frustum if ``r1`` differs) from ``p0`` to ``p1`` (3,)."""
        a = np.asarray(p0, dtype=np.float64)
        b = np.asarray(p1, dtype=np.float64)
        r1 = r0 if r1 is None else r1
        r0, r1 = max(r0, 1e-4), max(r1, 1e-4)
        u, w = _frame(b - a)
        t = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        ring = np.cos(t)[:, None] * u + np.sin(t)[:, None] * w  # (S, 3)
        v = np.concatenate([a + r0 * ring, b + r1 * ring, a[None], b[None]])
        n = segments
        i = np.arange(n)
        j = (i + 1) % n
        side = np.concatenate([np.stack([i, j, n + j], 1), np.stack([i, n + j, n + i], 1)])
        cap0 = np.stack([np.full(n, 2 * n), j, i], 1)
        cap1 = np.stack([np.full(n, 2 * n + 1), n + i, n + j], 1)
        self.add(v, np.concatenate([side, cap0, cap1]))

    def revolve(self, profile: ArrayLike, center: ArrayLike = (0, 0, 0), segments: int = 24,
                scale_xz: ArrayLike = (1.0, 1.0)) -> None:
        """Adds a solid of revolution about the vertical axis through ``center``.

        profile: (K, 2) points (r, y); the first and last must have r = 0 (the poles), the
        others r > 0, so the surface closes at the axis. ``scale_xz`` stretches the solid
        into an ellipse in plan (still closed).
        """
        p = np.asarray(profile, dtype=np.float64)
        if p.shape[0] < 3 or p[0, 0] != 0 or p[-1, 0] != 0 or np.any(p[1:-1, 0] <= 0):
            raise ValueError("profile: needs >= 3 points, poles at r = 0, interior r > 0")
        inner = p[1:-1]
        k = len(inner)
        t = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        sx, sz = scale_xz
        x = inner[:, :1] * np.cos(t)[None] * sx  # (K, S)
        z = inner[:, :1] * np.sin(t)[None] * sz
        y = np.broadcast_to(inner[:, 1:2], x.shape)
        rings = np.stack([x, y, z], -1).reshape(-1, 3)
        poles = np.array([[0, p[0, 1], 0], [0, p[-1, 1], 0]], dtype=np.float64)
        v = np.concatenate([rings, poles]) + np.asarray(center, dtype=np.float64)
        s = segments
        i = np.arange(s)
        j = (i + 1) % s
        faces = []
        for row in range(k - 1):
            a, b = row * s, (row + 1) * s
            faces.append(np.stack([a + i, b + j, a + j], 1))
            faces.append(np.stack([a + i, b + i, b + j], 1))
        bottom, top = k * s, k * s + 1
        faces.append(np.stack([np.full(s, bottom), i, j], 1))
        last = (k - 1) * s
        faces.append(np.stack([np.full(s, top), last + j, last + i], 1))
        self.add(v, np.concatenate(faces))

    def ring(self, loop: ArrayLike, center: ArrayLike = (0, 0, 0), segments: int = 24,
             scale_xz: ArrayLike = (1.0, 1.0)) -> None:
        """Adds a ring solid: the closed (r, y) polygon ``loop`` (K, 2), all r > 0, revolved."""
        p = np.asarray(loop, dtype=np.float64)
        if p.shape[0] < 3 or np.any(p[:, 0] <= 0):
            raise ValueError("loop: needs >= 3 points with r > 0")
        k = len(p)
        t = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        sx, sz = scale_xz
        x = p[:, :1] * np.cos(t)[None] * sx
        z = p[:, :1] * np.sin(t)[None] * sz
        y = np.broadcast_to(p[:, 1:2], x.shape)
        v = np.stack([x, y, z], -1).reshape(-1, 3) + np.asarray(center, dtype=np.float64)
        s = segments
        i = np.arange(s)
        j = (i + 1) % s
        faces = []
        for row in range(k):
            a, b = row * s, ((row + 1) % k) * s
            faces.append(np.stack([a + i, b + j, a + j], 1))
            faces.append(np.stack([a + i, b + i, b + j], 1))
        self.add(v, np.concatenate(faces))

    def torus(self, center: ArrayLike, major: float, minor: float, segments: int = 24,
              tube_segments: int = 8, rot: np.ndarray | None = None) -> None:
        """Adds a torus (ring in the xz plane unless rotated by ``rot`` (3, 3))."""
        t = np.linspace(0, 2 * np.pi, tube_segments, endpoint=False)
        loop = np.stack([major + minor * np.cos(t), minor * np.sin(t)], 1)
        tmp = Parts()
        tmp.ring(loop, segments=segments)
        v, f = tmp.parts[0]
        if rot is not None:
            v = v @ np.asarray(rot).T
        self.add(v + np.asarray(center, dtype=np.float64), f)

    def sphere(self, center: ArrayLike, radius: ArrayLike, segments: int = 16) -> None:
        """Adds an ellipsoid with radii ``radius`` (scalar or (3,)) at ``center``."""
        r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (3,))
        rows = max(segments // 2, 3)
        a = np.linspace(-np.pi / 2, np.pi / 2, rows + 1)
        prof = np.stack([np.cos(a), np.sin(a)], 1)
        prof[0, 0] = prof[-1, 0] = 0.0
        tmp = Parts()
        tmp.revolve(prof, segments=segments)
        v, f = tmp.parts[0]
        self.add(v * r + np.asarray(center, dtype=np.float64), f)

    def tube(self, points: ArrayLike, radius: float, segments: int = 10) -> None:
        """Adds a capped tube of ``radius`` swept along the polyline ``points`` (K, 3)."""
        p = np.asarray(points, dtype=np.float64)
        if len(p) < 2:
            raise ValueError("points: a tube needs >= 2 points")
        seg = np.diff(p, axis=0)
        seg /= np.linalg.norm(seg, axis=1, keepdims=True)
        tang = np.concatenate([seg[:1], seg[:-1] + seg[1:], seg[-1:]])
        tang /= np.linalg.norm(tang, axis=1, keepdims=True)
        u, _ = _frame(tang[0])
        t = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        rings = []
        for k in range(len(p)):
            # parallel transport: project the previous normal onto the new normal plane
            u = u - np.dot(u, tang[k]) * tang[k]
            u /= np.linalg.norm(u)
            w = np.cross(tang[k], u)
            rings.append(p[k] + radius * (np.cos(t)[:, None] * u + np.sin(t)[:, None] * w))
        k = len(p)
        v = np.concatenate(rings + [p[:1], p[-1:]])
        s = segments
        i = np.arange(s)
        j = (i + 1) % s
        faces = []
        for row in range(k - 1):
            a, b = row * s, (row + 1) * s
            faces.append(np.stack([a + i, a + j, b + j], 1))
            faces.append(np.stack([a + i, b + j, b + i], 1))
        faces.append(np.stack([np.full(s, k * s), j, i], 1))
        last = (k - 1) * s
        faces.append(np.stack([np.full(s, k * s + 1), last + i, last + j], 1))
        self.add(v, np.concatenate(faces))

    def prism(self, polygon: ArrayLike, y0: float, y1: float) -> None:
        """Adds a vertical prism: convex (x, z) ``polygon`` (K, 2) extruded from y0 to y1."""
        q = np.asarray(polygon, dtype=np.float64)
        k = len(q)
        lo = np.stack([q[:, 0], np.full(k, y0), q[:, 1]], 1)
        hi = np.stack([q[:, 0], np.full(k, y1), q[:, 1]], 1)
        c0 = np.array([[q[:, 0].mean(), y0, q[:, 1].mean()]])
        c1 = np.array([[q[:, 0].mean(), y1, q[:, 1].mean()]])
        v = np.concatenate([lo, hi, c0, c1])
        i = np.arange(k)
        j = (i + 1) % k
        faces = np.concatenate([
            np.stack([i, j, k + j], 1), np.stack([i, k + j, k + i], 1),
            np.stack([np.full(k, 2 * k), j, i], 1), np.stack([np.full(k, 2 * k + 1), k + i, k + j], 1),
        ])
        self.add(v, faces)


def rounded_rect(width: float, depth: float, radius: float, corner_segments: int = 4,
                 center: ArrayLike = (0, 0)) -> np.ndarray:
    """Returns a convex rounded rectangle (K, 2) in (x, z), counter-clockwise."""
    r = min(radius, width / 2 - 1e-4, depth / 2 - 1e-4)
    cx, cz = center
    pts = []
    for k, (sx, sz) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
        a0 = k * np.pi / 2
        for a in np.linspace(a0, a0 + np.pi / 2, corner_segments + 1):
            pts.append((cx + sx * (width / 2 - r) + r * np.cos(a), cz + sz * (depth / 2 - r) + r * np.sin(a)))
    return np.array(pts, dtype=np.float64)


def ellipse(width: float, depth: float, segments: int = 24, center: ArrayLike = (0, 0)) -> np.ndarray:
    """Returns an ellipse polygon (segments, 2) in (x, z) with full axes width and depth."""
    t = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    return np.stack([center[0] + width / 2 * np.cos(t), center[1] + depth / 2 * np.sin(t)], 1)


def arc(center: ArrayLike, radius: float, a0: float, a1: float, plane: str = "xy",
        steps: int = 10) -> np.ndarray:
    """Returns points (steps + 1, 3) on a circular arc from angle a0 to a1 in ``plane``."""
    c = np.asarray(center, dtype=np.float64)
    a = np.linspace(a0, a1, steps + 1)
    out = np.repeat(c[None], steps + 1, axis=0)
    i, j = {"xy": (0, 1), "yz": (2, 1), "xz": (0, 2)}[plane]
    out[:, i] += radius * np.cos(a)
    out[:, j] += radius * np.sin(a)
    return out


def fillet(points: ArrayLike, bend: float, steps: int = 5) -> np.ndarray:
    """Returns the polyline ``points`` (K, 3) with each interior corner rounded by radius ``bend``."""
    p = np.asarray(points, dtype=np.float64)
    out = [p[0]]
    for k in range(1, len(p) - 1):
        a, b, c = p[k - 1], p[k], p[k + 1]
        d0 = (a - b) / np.linalg.norm(a - b)
        d1 = (c - b) / np.linalg.norm(c - b)
        cosang = np.clip(np.dot(d0, d1), -1, 1)
        half = np.arccos(cosang) / 2
        if half < 1e-3 or half > np.pi / 2 - 1e-3:
            out.append(b)
            continue
        dist = min(bend / np.tan(half), 0.45 * np.linalg.norm(a - b), 0.45 * np.linalg.norm(c - b))
        s, e = b + d0 * dist, b + d1 * dist
        # quadratic Bezier through the corner is a good, cheap stand-in for the arc
        for t in np.linspace(0, 1, steps + 1):
            out.append((1 - t) ** 2 * s + 2 * (1 - t) * t * b + t ** 2 * e)
    out.append(p[-1])
    return np.array(out)
