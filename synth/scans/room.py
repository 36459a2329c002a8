"""Room layouts: a floor, four walls, optional clutter and 3-12 furniture objects.

World frame: ScanNet's (Z up, floor at z = 0, room spanning [0, sx] x [0, sy]). Objects are
given in their CAD frame (+Y up, front -Z, metres, centred on their bounding box); a placed
object's rotation is `R_z(yaw) @ B` with B: CAD X -> world X, CAD Y -> world Z,
CAD Z -> world -Y (the convention of `OrientedBox.from_yaw(up="z")`), so its world box is
exactly its CAD bounding box moved into the room.

Placement: objects are tried in order; each one goes against a wall (its back to the wall,
facing into the room), side by side with an object already placed (same heading, touching
along its X axis), or free with a random heading. Footprints (oriented rectangles grown by a
small clearance) must not overlap each other and must stay inside the room; an object that
finds no place after a bounded number of tries is left out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from geometry import OrientedBox

# face labels of the scene mesh besides object indices (>= 0)
FLOOR, WALL, CLUTTER = -1, -2, -3

# categories whose top is flat enough to carry items (table, cabinet, bookshelf, bed, file cabinet)
_FLAT_TOPS = {"04379243", "02933112", "02871439", "02818832", "03337140"}
_B = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # CAD Y-up -> world Z-up


@dataclass(frozen=True)
class RoomConfig:
    """Room size ranges and placement probabilities."""

    size_x: tuple[float, float] = (3.6, 6.0)
    size_y: tuple[float, float] = (3.2, 5.2)
    wall_height: float = 2.5
    tile: float = 0.25  # tessellation of floor and walls (the rasteriser drops near triangles)
    p_wall: float = 0.45
    p_side_by_side: float = 0.2
    clearance: float = 0.03  # minimum gap between footprints (m)
    wall_gap: tuple[float, float] = (0.0, 0.04)
    clutter: tuple[int, int] = (0, 4)  # number of small unannotated boxes on the floor
    p_top_clutter: float = 0.6  # chance that a flat-topped object carries small items
    top_clutter: tuple[int, int] = (1, 4)
    tries: int = 60


@dataclass
class PlacedObject:
    """One object in the room: its CAD-frame mesh, world box and bookkeeping."""

    index: int
    synset: str
    mesh_local: trimesh.Trimesh  # CAD frame, metres, centred on its bounding box
    box: OrientedBox  # world box = CAD bounding box placed
    yaw: float
    placement: str  # "wall", "side", "free"
    source: str = "fresh"  # "fresh" or "altered:<cad_id>"
    extra: dict = field(default_factory=dict)

    def mesh_world(self) -> trimesh.Trimesh:
        """Returns the object mesh in world coordinates."""
        v = self.mesh_local.vertices @ self.box.rotation.T + self.box.center
        return trimesh.Trimesh(v, self.mesh_local.faces, process=False)


@dataclass
class Room:
    """A laid-out room: size, objects and the clean scene mesh with per-face labels."""

    size: tuple[float, float, float]
    objects: list[PlacedObject]
    vertices: np.ndarray  # (V, 3) float64 world
    faces: np.ndarray  # (F, 3) int64
    face_labels: np.ndarray  # (F,) int32: object index, FLOOR, WALL or CLUTTER
    clutter_boxes: list[OrientedBox] = field(default_factory=list)

    def face_normals(self) -> np.ndarray:
        """Returns unit face normals (F, 3) of the scene mesh."""
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def _grid_quad(origin: np.ndarray, du: np.ndarray, dv: np.ndarray, nu: int, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """Returns a tessellated rectangle origin + s du + t dv, s,t in [0,1], as (V,3), (F,3)."""
    s = np.linspace(0, 1, nu + 1)
    t = np.linspace(0, 1, nv + 1)
    ss, tt = np.meshgrid(s, t, indexing="ij")
    verts = origin + ss.reshape(-1, 1) * du + tt.reshape(-1, 1) * dv
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return verts, faces


def structure_mesh(sx: float, sy: float, h: float, tile: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Returns floor and wall surfaces (V, 3), (F, 3) and labels (F,), normals facing inwards."""
    parts = []
    nx, ny, nz = (max(1, int(np.ceil(v / tile))) for v in (sx, sy, h))
    parts.append((_grid_quad(np.zeros(3), np.array([sx, 0, 0]), np.array([0, sy, 0]), nx, ny), FLOOR))
    walls = [
        (np.array([0, 0, 0.0]), np.array([0, 0, h]), np.array([sx, 0, 0]), nz, nx),
        (np.array([sx, 0, 0.0]), np.array([0, 0, h]), np.array([0, sy, 0]), nz, ny),
        (np.array([sx, sy, 0.0]), np.array([0, 0, h]), np.array([-sx, 0, 0]), nz, nx),
        (np.array([0, sy, 0.0]), np.array([0, 0, h]), np.array([0, -sy, 0]), nz, ny),
    ]
    for o, du, dv, nu, nv in walls:
        parts.append((_grid_quad(o, du, dv, nu, nv), WALL))
    verts, faces, labels, off = [], [], [], 0
    for (v, f), lab in parts:
        verts.append(v)
        faces.append(f + off)
        labels.append(np.full(len(f), lab, np.int32))
        off += len(v)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(labels)


def _footprint(center_xy: np.ndarray, half: np.ndarray, yaw: float) -> np.ndarray:
    """Returns the 4 world XY corners (4, 2) of a footprint with half sizes (hx, hz) at yaw."""
    c, s = np.cos(yaw), np.sin(yaw)
    ax = np.array([c, s])  # box X in world
    az = np.array([s, -c])  # box Z in world (R_z(yaw) @ (0, -1, 0))
    signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
    return center_xy + signs[:, :1] * half[0] * ax + signs[:, 1:] * half[1] * az


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Returns True when two convex polygons (4, 2) overlap (separating-axis test)."""
    for poly in (a, b):
        for i in range(len(poly)):
            e = poly[(i + 1) % len(poly)] - poly[i]
            n = np.array([-e[1], e[0]])
            pa, pb = a @ n, b @ n
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


def layout_room(
    meshes: list[tuple[str, trimesh.Trimesh, str]],
    rng: np.random.Generator,
    config: RoomConfig = RoomConfig(),
) -> Room:
    """Returns a room with the given objects placed (those that fit) and its scene mesh.

    meshes: (synset, mesh in CAD frame in metres centred on its bounding box, source tag) per
    object, in placement order.
    """
    sx = float(rng.uniform(*config.size_x))
    sy = float(rng.uniform(*config.size_y))
    h = config.wall_height
    placed: list[PlacedObject] = []
    polys: list[np.ndarray] = []
    cl = config.clearance

    def fits(poly: np.ndarray) -> bool:
        if poly.min() < cl / 2 or poly[:, 0].max() > sx - cl / 2 or poly[:, 1].max() > sy - cl / 2:
            return False
        return not any(_overlap(poly, p) for p in polys)

    for synset, mesh, source in meshes:
        ext = mesh.bounding_box.extents  # CAD frame (x, y up, z)
        half = np.array([ext[0] / 2 + cl / 2, ext[2] / 2 + cl / 2])
        chosen = None
        for _ in range(config.tries):
            r = rng.random()
            if r < config.p_wall:
                wall = int(rng.integers(4))
                gap = rng.uniform(*config.wall_gap)
                # yaw so that the front (world R_z(yaw) (0, 1, 0)) points into the room
                yaw = [0.0, np.pi / 2, np.pi, -np.pi / 2][wall]
                d = ext[2] / 2 + gap
                if wall == 0:
                    xy = np.array([rng.uniform(half[0], sx - half[0]), d])
                elif wall == 1:
                    xy = np.array([sx - d, rng.uniform(half[0], sy - half[0])])
                elif wall == 2:
                    xy = np.array([rng.uniform(half[0], sx - half[0]), sy - d])
                else:
                    xy = np.array([d, rng.uniform(half[0], sy - half[0])])
                kind = "wall"
            elif r < config.p_wall + config.p_side_by_side and placed:
                nb = placed[int(rng.integers(len(placed)))]
                yaw = nb.yaw
                side = 1.0 if rng.random() < 0.5 else -1.0
                ax = np.array([np.cos(yaw), np.sin(yaw)])
                az = np.array([np.sin(yaw), -np.cos(yaw)])
                gap = cl + rng.uniform(0.0, 0.1)
                along = nb.box.extents[0] / 2 + ext[0] / 2 + gap
                # align the backs (useful against walls): shift along Z by the depth difference
                back = (nb.box.extents[2] - ext[2]) / 2
                xy = nb.box.center[:2] + side * along * ax + back * az
                kind = "side"
            else:
                yaw = float(rng.uniform(-np.pi, np.pi))
                xy = np.array([rng.uniform(0, sx), rng.uniform(0, sy)])
                kind = "free"
            poly = _footprint(xy, half, yaw)
            if fits(poly):
                chosen = (xy, yaw, kind, poly)
                break
        if chosen is None:
            continue
        xy, yaw, kind, poly = chosen
        c, s = np.cos(yaw), np.sin(yaw)
        rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        box = OrientedBox.from_matrix(np.array([xy[0], xy[1], ext[1] / 2]), ext, rz @ _B)
        polys.append(poly)
        placed.append(PlacedObject(len(placed), synset, mesh, box, float(yaw), kind, source))

    # clutter: small boxes on the floor, not annotated, not overlapping objects
    clutter_boxes: list[OrientedBox] = []
    for _ in range(int(rng.integers(config.clutter[0], config.clutter[1] + 1))):
        ext = rng.uniform([0.1, 0.05, 0.1], [0.4, 0.35, 0.4])
        for _ in range(config.tries):
            yaw = float(rng.uniform(-np.pi, np.pi))
            xy = np.array([rng.uniform(0, sx), rng.uniform(0, sy)])
            poly = _footprint(xy, np.array([ext[0] / 2 + cl, ext[2] / 2 + cl]), yaw)
            if fits(poly) and poly.min() >= 0 and poly[:, 0].max() <= sx and poly[:, 1].max() <= sy:
                c, s = np.cos(yaw), np.sin(yaw)
                rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
                clutter_boxes.append(OrientedBox.from_matrix([xy[0], xy[1], ext[1] / 2], ext, rz @ _B))
                polys.append(poly)
                break

    # small items on flat tops (tables, cabinets, beds, ...): the neighbour clutter that real
    # crops are full of; boxes resting on the object's bounding-box top
    for obj in placed:
        if obj.synset not in _FLAT_TOPS or rng.random() >= config.p_top_clutter:
            continue
        top = float(obj.box.center[2] + obj.box.extents[1] / 2)
        for _ in range(int(rng.integers(config.top_clutter[0], config.top_clutter[1] + 1))):
            ext = rng.uniform([0.06, 0.03, 0.06], [0.3, 0.3, 0.3])
            ext[[0, 2]] = np.minimum(ext[[0, 2]], 0.45 * obj.box.extents[[0, 2]])
            local = rng.uniform(-0.5, 0.5, 2) * (obj.box.extents[[0, 2]] - ext[[0, 2]])
            xy = obj.box.center[:2] + local[0] * obj.box.rotation[:2, 0] + local[1] * obj.box.rotation[:2, 2]
            yaw = float(obj.yaw + rng.uniform(-0.6, 0.6))
            c, s = np.cos(yaw), np.sin(yaw)
            rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
            clutter_boxes.append(OrientedBox.from_matrix([xy[0], xy[1], top + ext[1] / 2], ext, rz @ _B))

    verts, faces, labels = structure_mesh(sx, sy, h, config.tile)
    vlist, flist, llist, off = [verts], [faces], [labels], len(verts)
    for obj in placed:
        m = obj.mesh_world()
        vlist.append(m.vertices)
        flist.append(np.asarray(m.faces) + off)
        llist.append(np.full(len(m.faces), obj.index, np.int32))
        off += len(m.vertices)
    for cb in clutter_boxes:
        m = trimesh.creation.box(cb.extents)
        v = m.vertices @ cb.rotation.T + cb.center
        vlist.append(v)
        flist.append(np.asarray(m.faces) + off)
        llist.append(np.full(len(m.faces), CLUTTER, np.int32))
        off += len(v)
    return Room(size=(sx, sy, h), objects=placed, vertices=np.concatenate(vlist),
                faces=np.concatenate(flist).astype(np.int64), face_labels=np.concatenate(llist),
                clutter_boxes=clutter_boxes)


def label_points(points: np.ndarray, room: Room, floor_band: float = 0.04,
                 wall_band: float = 0.05, object_margin: float = 0.05) -> np.ndarray:
    """Returns a label (N,) int32 per world point (N, 3) of a reconstruction of `room`.

    Clutter items first, then objects (the object whose box grown by `object_margin` contains
    the point, nearest centre in box units on ties), then floor (z below `floor_band`), walls (within `wall_band`
    of a wall plane), clutter boxes, else CLUTTER.
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    labels = np.full(n, CLUTTER, np.int32)
    best = np.full(n, np.inf)
    # points on clutter items (grown by 2 cm) are clutter even where they touch an object
    in_clutter = np.zeros(n, bool)
    for cb in room.clutter_boxes:
        in_clutter |= cb.contains(pts, margin=0.02)
    best[in_clutter] = -1.0
    for obj in room.objects:
        local = obj.box.world_to_box(pts)
        rel = np.max(np.abs(local) / (obj.box.extents / 2 + object_margin), axis=1)
        inside = rel <= 1.0
        # points at floor level below an object belong to the floor, not the object
        inside &= pts[:, 2] > floor_band * 0.5
        better = inside & (rel < best)
        labels[better] = obj.index
        best[better] = rel[better]
    free = best == np.inf  # neither an object nor a clutter item
    sx, sy, _ = room.size
    floor = free & (pts[:, 2] < floor_band)
    labels[floor] = FLOOR
    dw = np.minimum.reduce([pts[:, 0], sx - pts[:, 0], pts[:, 1], sy - pts[:, 1]])
    labels[free & ~floor & (dw < wall_band)] = WALL
    return labels
