"""Room layouts: a floor, four walls, optional clutter and 3-12 furniture objects.

World frame: ScanNet's (Z up, floor at z = 0, room spanning [0, sx] x [0, sy]). Objects are
given in their CAD frame (+Y up, front -Z, metres, centred on their bounding box); a placed
object's rotation is `R_z(yaw) @ B` with B: CAD X -> world X, CAD Y -> world Z,
CAD Z -> world -Y (the convention of `OrientedBox.from_yaw(up="z")`), so its world box is
exactly its CAD bounding box moved into the room.

Placement: objects are tried in order; each one goes against a wall (its back to the wall,
facing into the room), side by side with an object already placed (same heading, touching
along its X axis), free with a random heading, or (chairs, trash bins, bags) tucked under a
table. Footprints (oriented rectangles grown by a small clearance) must not overlap each other
and must stay inside the room, except that a tucked object may reach under its table's top
when the two solids (voxelised, `solid_grid`) do not intersect; an object that finds no place
after a bounded number of tries is left out. Unannotated clutter: boxes on the floor, and
small items resting on the objects' supports found in their solid grids (tops, seats,
mattresses, shelves, the floor under a table), inside the objects' boxes as in real scans.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from geometry import OrientedBox

# face labels of the scene mesh besides object indices (>= 0)
FLOOR, WALL, CLUTTER = -1, -2, -3

_TABLE = "04379243"
# categories that are pushed under a table's top in real rooms (chair, trash bin, bag)
_TUCKABLE = {"03001627", "02747177", "02773838"}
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
    p_items: float = 0.9  # chance that an object carries small items (on a top, seat, shelf or beneath)
    items: tuple[int, int] = (2, 6)
    # more tries per m^2 of an object's footprint: a counter or a bed holds more than a stool (0: off)
    items_per_m2: float = 0.0
    item_min: tuple[float, float, float] = (0.08, 0.04, 0.08)  # item size range (x, y up, z) in m
    item_max: tuple[float, float, float] = (0.45, 0.35, 0.45)
    # share of floor clutter set against an object (bags, boxes, laundry stand by furniture; 0: off)
    p_clutter_by_object: float = 0.0
    side_gap: tuple[float, float] = (0.0, 0.1)  # extra gap (m) of side-by-side objects over `clearance`
    p_tucked: float = 0.7  # chance that a chair, trash bin or bag is tried under a table first
    collision_res: int = 24  # solid grid (per object) for the item-support and tucking tests
    tries: int = 60


@dataclass
class PlacedObject:
    """One object in the room: its CAD-frame mesh, world box and bookkeeping."""

    index: int
    synset: str
    mesh_local: trimesh.Trimesh  # CAD frame, metres, centred on its bounding box
    box: OrientedBox  # world box = CAD bounding box placed
    yaw: float
    placement: str  # "wall", "side", "free", "tucked"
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


def solid_grid(mesh_local: trimesh.Trimesh, res: int) -> np.ndarray:
    """Returns the solid occupancy (res, res, res) bool of a CAD-frame mesh over its own
    bounding box (axes x, y up, z), the shape used by the support and collision tests."""
    from geometry import GridSpec, voxelize_mesh

    return voxelize_mesh(mesh_local, GridSpec(int(res), 0), solid=True).occupancy.astype(bool)


def _occupied_points(box: OrientedBox, occ: np.ndarray) -> np.ndarray:
    """Returns world points (N, 3) sampling the occupied voxels of `occ` in `box`: 8 points
    per voxel at its quarter positions, so thin parts of the other object are not missed."""
    res = occ.shape[0]
    idx = np.argwhere(occ).astype(np.float64)
    sub = np.array([[a, b, c] for a in (0.25, 0.75) for b in (0.25, 0.75) for c in (0.25, 0.75)])
    local = ((idx[:, None, :] + sub[None]) / res - 0.5).reshape(-1, 3) * box.extents
    return local @ box.rotation.T + box.center


def _hits(points: np.ndarray, box: OrientedBox, occ: np.ndarray) -> bool:
    """Returns True when any world point falls in an occupied voxel of `occ` in `box`."""
    res = occ.shape[0]
    idx = np.floor((box.world_to_box(points) / box.extents + 0.5) * res).astype(np.int64)
    inside = np.all((idx >= 0) & (idx < res), axis=1)
    ii = idx[inside]
    return bool(occ[ii[:, 0], ii[:, 1], ii[:, 2]].any())


def solids_collide(box_a: OrientedBox, occ_a: np.ndarray, box_b: OrientedBox, occ_b: np.ndarray) -> bool:
    """Returns True when two placed solids intersect (tested both ways at voxel resolution)."""
    return _hits(_occupied_points(box_a, occ_a), box_b, occ_b) or _hits(_occupied_points(box_b, occ_b), box_a, occ_a)


def support_item(obj: PlacedObject, occ: np.ndarray, rng: np.random.Generator,
                 min_gap: float = 0.08, min_cover: float = 0.6,
                 size_range: tuple[tuple, tuple] = ((0.08, 0.04, 0.08), (0.45, 0.35, 0.45))) -> OrientedBox | None:
    """Returns a small box resting on a support of `obj` inside its bounding box, or None.

    A footprint is drawn inside the object's footprint; within its voxel columns of the solid
    grid `occ`, a support is a level occupied under at least `min_cover` of the footprint with
    free space above it across the whole footprint (a table or cabinet top, a seat, a
    mattress, a shelf; not a rod or a lamp arm), or the floor beneath the object where the
    columns are free from the floor up to such a level (under a table or a chair). One support is drawn uniformly; the item's height fits the free gap above it.
    """
    ext = obj.box.extents  # (x, y up, z), CAD axes
    res = occ.shape[0]
    size = rng.uniform(list(size_range[0]), list(size_range[1]))
    size[[0, 2]] = np.minimum(size[[0, 2]], 0.5 * ext[[0, 2]])
    dyaw = float(rng.uniform(-0.5, 0.5))
    c, s = abs(np.cos(dyaw)), abs(np.sin(dyaw))
    hx, hz = c * size[0] / 2 + s * size[2] / 2, s * size[0] / 2 + c * size[2] / 2
    if 2 * hx >= ext[0] or 2 * hz >= ext[2]:
        return None
    cx = float(rng.uniform(-ext[0] / 2 + hx, ext[0] / 2 - hx))
    cz = float(rng.uniform(-ext[2] / 2 + hz, ext[2] / 2 - hz))

    def cols(center: float, half: float, e: float) -> slice:
        lo = int(np.clip(np.floor(((center - half) / e + 0.5) * res), 0, res - 1))
        hi = int(np.clip(np.floor(((center + half) / e + 0.5) * res), 0, res - 1))
        return slice(lo, hi + 1)

    column = occ[cols(cx, hx, ext[0]), :, cols(cz, hz, ext[2])]
    occupied = column.any(axis=(0, 2))  # (res,) per height level
    cover = column.mean(axis=(0, 2))  # share of the footprint's columns occupied per level
    vy = ext[1] / res
    supports = []  # (level j: the item rests on top of level j; -1 = the floor, free gap in m)
    for j in range(-1, res):
        if (j >= 0 and cover[j] < min_cover) or (j + 1 < res and occupied[j + 1]):
            continue
        above = occupied[j + 1:]
        if not above.any():
            if j == -1:
                continue  # nothing above: an item on the open floor, not on or under the object
            gap = np.inf
        else:
            first = j + 1 + int(np.argmax(above))
            if j == -1 and cover[first] < min_cover:
                continue  # beneath a rod or an arm, not under a top
            gap = (first - j - 1) * vy
        if gap >= min_gap:
            supports.append((j, gap))
    if not supports:
        return None
    j, gap = supports[int(rng.integers(len(supports)))]
    height = float(min(size[1], 0.85 * gap))
    local = np.array([cx, -ext[1] / 2 + (j + 1) * vy + height / 2, cz])
    yaw = obj.yaw + dyaw
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]])
    return OrientedBox.from_matrix(obj.box.center + obj.box.rotation @ local,
                                   np.array([size[0], height, size[2]]), rz @ _B)


@dataclass
class _Floor:
    """The floor being furnished: the room's size and the footprints taken so far."""

    sx: float
    sy: float
    clearance: float
    polys: list[np.ndarray] = field(default_factory=list)

    def fits(self, poly: np.ndarray, allow: int = -1) -> bool:
        """Returns True when `poly` lies inside the room and overlaps no footprint but `allow`'s."""
        cl = self.clearance
        if poly.min() < cl / 2 or poly[:, 0].max() > self.sx - cl / 2 or poly[:, 1].max() > self.sy - cl / 2:
            return False
        return not any(_overlap(poly, p) for i, p in enumerate(self.polys) if i != allow)


def _yaw_box(xy: np.ndarray, ext: np.ndarray, yaw: float) -> OrientedBox:
    """Returns the world box of an object of CAD extents `ext` standing on the floor at `xy`, `yaw`."""
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return OrientedBox.from_matrix(np.array([xy[0], xy[1], ext[1] / 2]), ext, rz @ _B)


def _tucked_spot(tables: list[PlacedObject], ext: np.ndarray, half: np.ndarray, occ: np.ndarray,
                 floor: _Floor, solids: list[np.ndarray], rng: np.random.Generator):
    """Returns (xy, yaw, poly) under a random side of a random table, or None when it does not fit.

    The object faces the table, the front part of its footprint under the top; the footprints
    may overlap the table's, the solids must stay apart.
    """
    tb = tables[int(rng.integers(len(tables)))]
    side = int(rng.integers(4))
    axis, sign = (0, 2)[side // 2], (1.0, -1.0)[side % 2]
    normal = sign * tb.box.rotation[:2, axis]
    tangent = tb.box.rotation[:2, 2 - axis]
    reach = max(tb.box.extents[2 - axis] / 2 - ext[0] / 2, 0.0)
    overlap = rng.uniform(0.15, 0.7) * ext[2]
    xy = (tb.box.center[:2] + normal * (tb.box.extents[axis] / 2 + ext[2] / 2 - overlap)
          + tangent * rng.uniform(-reach, reach))
    yaw = float(np.arctan2(normal[0], -normal[1]) + rng.uniform(-0.15, 0.15))
    poly = _footprint(xy, half, yaw)
    if not floor.fits(poly, allow=tb.index):
        return None
    if solids_collide(_yaw_box(xy, ext, yaw), occ, tb.box, solids[tb.index]):
        return None
    return xy, yaw, poly


def _wall_spot(ext: np.ndarray, half: np.ndarray, floor: _Floor, config: RoomConfig,
               rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Returns (xy, yaw) with the object's back against a random wall, facing into the room."""
    sx, sy = floor.sx, floor.sy
    wall = int(rng.integers(4))
    gap = rng.uniform(*config.wall_gap)
    # yaw so that the front (world R_z(yaw) (0, 1, 0)) points into the room
    yaw = [0.0, np.pi / 2, np.pi, -np.pi / 2][wall]
    d = ext[2] / 2 + gap

    def along(length: float) -> float:  # an object wider than the wall gets a spot the floor rejects
        return float(rng.uniform(half[0], max(length - half[0], half[0])))

    if wall == 0:
        xy = np.array([along(sx), d])
    elif wall == 1:
        xy = np.array([sx - d, along(sy)])
    elif wall == 2:
        xy = np.array([along(sx), sy - d])
    else:
        xy = np.array([d, along(sy)])
    return xy, yaw


def _side_spot(placed: list[PlacedObject], ext: np.ndarray, cl: float, rng: np.random.Generator,
               side_gap: tuple[float, float] = (0.0, 0.1)) -> tuple[np.ndarray, float]:
    """Returns (xy, yaw) beside a random placed object: same heading, along its X axis, backs aligned."""
    nb = placed[int(rng.integers(len(placed)))]
    yaw = nb.yaw
    side = 1.0 if rng.random() < 0.5 else -1.0
    ax = np.array([np.cos(yaw), np.sin(yaw)])
    az = np.array([np.sin(yaw), -np.cos(yaw)])
    gap = cl + rng.uniform(*side_gap)
    along = nb.box.extents[0] / 2 + ext[0] / 2 + gap
    # align the backs (useful against walls): shift along Z by the depth difference
    back = (nb.box.extents[2] - ext[2]) / 2
    return nb.box.center[:2] + side * along * ax + back * az, yaw


def _free_spot(floor: _Floor, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Returns (xy, yaw) anywhere in the room with a random heading."""
    yaw = float(rng.uniform(-np.pi, np.pi))
    return np.array([rng.uniform(0, floor.sx), rng.uniform(0, floor.sy)]), yaw


def _place(synset: str, ext: np.ndarray, occ: np.ndarray, placed: list[PlacedObject],
           solids: list[np.ndarray], floor: _Floor, config: RoomConfig, rng: np.random.Generator):
    """Returns (xy, yaw, placement, footprint) of the first spot that fits, or None after `tries`.

    Each try draws a strategy: tucked under a table (the first third of the tries of a
    tuckable object that drew it), against a wall, beside a placed object, or free.
    """
    cl = config.clearance
    half = np.array([ext[0] / 2 + cl / 2, ext[2] / 2 + cl / 2])
    tables = [p for p in placed if p.synset == _TABLE]
    tuck = synset in _TUCKABLE and bool(tables) and rng.random() < config.p_tucked
    for attempt in range(config.tries):
        r = rng.random()  # drawn on tucked tries too (the draw order makes the scenes)
        if tuck and attempt < config.tries // 3:
            spot = _tucked_spot(tables, ext, half, occ, floor, solids, rng)
            if spot is not None:
                xy, yaw, poly = spot
                return xy, yaw, "tucked", poly
            continue
        if r < config.p_wall:
            xy, yaw = _wall_spot(ext, half, floor, config, rng)
            kind = "wall"
        elif r < config.p_wall + config.p_side_by_side and placed:
            xy, yaw = _side_spot(placed, ext, cl, rng, config.side_gap)
            kind = "side"
        else:
            xy, yaw = _free_spot(floor, rng)
            kind = "free"
        poly = _footprint(xy, half, yaw)
        if floor.fits(poly):
            return xy, yaw, kind, poly
    return None


def _by_object_spot(placed: list[PlacedObject], ext: np.ndarray, cl: float,
                    rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Returns (xy, yaw) of a floor box set against a random side of a random placed object."""
    nb = placed[int(rng.integers(len(placed)))]
    side = int(rng.integers(4))
    axis, sign = (0, 2)[side // 2], (1.0, -1.0)[side % 2]
    normal = sign * nb.box.rotation[:2, axis]
    tangent = nb.box.rotation[:2, 2 - axis]
    reach = max(nb.box.extents[2 - axis] / 2 - ext[2 - axis] / 2, 0.0)
    xy = (nb.box.center[:2] + normal * (nb.box.extents[axis] / 2 + ext[axis] / 2 + 1.6 * cl)
          + tangent * rng.uniform(-reach, reach))
    return xy, nb.yaw


def _floor_clutter(floor: _Floor, config: RoomConfig, rng: np.random.Generator,
                   placed: list[PlacedObject] = ()) -> list[OrientedBox]:
    """Returns small boxes on the floor, not annotated, not overlapping objects (their footprints
    join the floor's); with `p_clutter_by_object`, that share is tried against an object first."""
    cl = config.clearance
    sx, sy = floor.sx, floor.sy
    boxes: list[OrientedBox] = []
    for _ in range(int(rng.integers(config.clutter[0], config.clutter[1] + 1))):
        ext = rng.uniform([0.1, 0.05, 0.1], [0.4, 0.35, 0.4])
        by_object = config.p_clutter_by_object > 0 and bool(placed) and rng.random() < config.p_clutter_by_object
        for attempt in range(config.tries):
            if by_object and attempt < config.tries // 2:
                xy, yaw = _by_object_spot(list(placed), ext, cl, rng)
            else:
                yaw = float(rng.uniform(-np.pi, np.pi))
                xy = np.array([rng.uniform(0, sx), rng.uniform(0, sy)])
            poly = _footprint(xy, np.array([ext[0] / 2 + cl, ext[2] / 2 + cl]), yaw)
            if floor.fits(poly) and poly.min() >= 0 and poly[:, 0].max() <= sx and poly[:, 1].max() <= sy:
                c, s = np.cos(yaw), np.sin(yaw)
                rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
                boxes.append(OrientedBox.from_matrix([xy[0], xy[1], ext[1] / 2], ext, rz @ _B))
                floor.polys.append(poly)
                break
    return boxes


def _object_items(placed: list[PlacedObject], solids: list[np.ndarray], config: RoomConfig,
                  rng: np.random.Generator) -> list[OrientedBox]:
    """Returns small items on and under the objects (books on shelves, pillows on beds, boxes
    under tables): the neighbour clutter real crops are full of, inside the objects' boxes."""
    items: list[OrientedBox] = []
    for obj in placed:
        if rng.random() >= config.p_items:
            continue
        count = int(rng.integers(config.items[0], config.items[1] + 1))
        if config.items_per_m2 > 0:
            count += int(rng.poisson(config.items_per_m2 * obj.box.extents[0] * obj.box.extents[2]))
        for _ in range(count):
            item = support_item(obj, solids[obj.index], rng, size_range=(config.item_min, config.item_max))
            if item is not None:
                items.append(item)
    return items


def _scene_mesh(size: tuple[float, float, float], tile: float, placed: list[PlacedObject],
                clutter_boxes: list[OrientedBox]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Returns the scene mesh (V, 3), (F, 3) int64 and face labels (F,): structure, objects, clutter."""
    verts, faces, labels = structure_mesh(*size, tile)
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
    return np.concatenate(vlist), np.concatenate(flist).astype(np.int64), np.concatenate(llist)


def layout_room(
    meshes: list[tuple[str, trimesh.Trimesh, str]],
    rng: np.random.Generator,
    config: RoomConfig = RoomConfig(),
) -> Room:
    """Returns a room with the given objects placed (those that fit) and its scene mesh.

    meshes: (synset, mesh in CAD frame in metres centred on its bounding box, source tag) per
    object, tables are placed first, then the others in the given order.
    """
    sx = float(rng.uniform(*config.size_x))
    sy = float(rng.uniform(*config.size_y))
    floor = _Floor(sx, sy, config.clearance)
    placed: list[PlacedObject] = []
    solids: list[np.ndarray] = []  # per placed object, solid_grid of its mesh
    # tables first, so that chairs drawn for the room can be tucked under them
    order = sorted(range(len(meshes)), key=lambda i: meshes[i][0] != _TABLE)
    for synset, mesh, source in (meshes[i] for i in order):
        ext = mesh.bounding_box.extents  # CAD frame (x, y up, z)
        occ = solid_grid(mesh, config.collision_res)
        spot = _place(synset, ext, occ, placed, solids, floor, config, rng)
        if spot is None:
            continue
        xy, yaw, kind, poly = spot
        floor.polys.append(poly)
        solids.append(occ)
        placed.append(PlacedObject(len(placed), synset, mesh, _yaw_box(xy, ext, yaw), float(yaw), kind, source))
    clutter_boxes = _floor_clutter(floor, config, rng, placed)
    clutter_boxes += _object_items(placed, solids, config, rng)
    size = (sx, sy, config.wall_height)
    vertices, faces, labels = _scene_mesh(size, config.tile, placed, clutter_boxes)
    return Room(size=size, objects=placed, vertices=vertices, faces=faces, face_labels=labels,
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
