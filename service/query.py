"""Query handling: a validated /retrieve request -> voxel grids -> embeddings -> ranked matches.

``retrieve`` is the one retrieval pipeline; the HTTP entry (service/routes/retrieve.py) and
`cadret retrieve --index` (service/commands.py) both call it. Point queries are cropped and
voxelised with ``geometry.voxelize_crop`` in the query box's frame. Every problem raises
``InvalidInputError`` / ``LimitExceededError`` naming the field.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from geometry import (
    GridSpec,
    OrientedBox,
    crop_mesh_points,
    crop_points,
    scale_vector,
    voxelize_crop,
    voxelize_points,
)
from geometry.crop import CROP_SAMPLE_DENSITY
from geometry.overlap import turn_grid, turn_scale
from index.rerank import (
    BOX_SEARCH,
    HEADING_TURNS,
    SIZE_RANGE,
    SIZE_TAU,
    Ranked,
    Ranking,
    box_size,
    candidate_pool,
    floor_layers,
    rank_candidates,
)
from readers.shapenet import resolve_category
from service.batcher import SearchParams
from service.errors import InvalidInputError, LimitExceededError
from service.schemas import (
    Base64Faces,
    Base64Points,
    Box,
    DenseVoxels,
    FilePart,
    MatrixRotation,
    MeshObject,
    PackedVoxels,
    PointsObject,
    QuaternionRotation,
    RetrieveRequest,
    Scan2CADBox,
    SparseVoxels,
    VoxelObject,
    WorldAxisBox,
    YawRotation,
)


@dataclass(frozen=True)
class QueryGrid:
    """One query object ready for the encoder.

    occupancy: (R, R, R) bool in the box frame; scale: (3,) float32 unit norm; box: the box the
    transforms place the CAD into; for a voxel query without a box, the grid's own frame:
    centred, extents = scale, no rotation (``metric`` False: its size means nothing).
    warnings: what looked suspicious in the input.
    """

    occupancy: np.ndarray
    scale: np.ndarray
    box: OrientedBox
    warnings: tuple[str, ...] = ()
    metric: bool = True

    def metric_size(self) -> float | None:
        """The box diagonal the re-rank compares with the CADs' real sizes (metres), None when
        the box is not a real one or lies outside ``index.rerank.SIZE_RANGE``."""
        return box_size(np.linalg.norm(self.box.extents)) if self.metric else None

    @property
    def box_matrix(self) -> np.ndarray:
        """(4, 4) the unit box onto ``box`` (``OrientedBox.matrix()``)."""
        return self.box.matrix()

    def resized_box(self, factors) -> OrientedBox:
        """Returns the query's box with its extents scaled by ``factors`` (x, y, z) about its centre."""
        return OrientedBox(self.box.center, self.box.extents * np.asarray(factors, np.float64), self.box.rotation)

    def turned(self, quarter_turns: int) -> QueryGrid:
        """Returns the same object in its box turned by ``quarter_turns`` * 90 degrees about +Y."""
        if quarter_turns % 4 == 0:
            return self
        return QueryGrid(turn_grid(self.occupancy, quarter_turns),
                         turn_scale(self.scale, quarter_turns).astype(np.float32),
                         self.box.turned(quarter_turns), self.warnings, self.metric)


def _decode_b64(text: str, field: str) -> bytes:
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise InvalidInputError(f"`{field}` is not valid base64", field) from None


def to_box(box: Box | Scan2CADBox | WorldAxisBox, field: str) -> OrientedBox:
    """Returns the OrientedBox of a request box; InvalidInputError naming the bad sub-field."""
    if isinstance(box, Scan2CADBox):
        return _scan2cad_box(box, field)
    if isinstance(box, WorldAxisBox):
        return _world_axis_box(box, field)
    rot = box.rotation
    try:
        if isinstance(rot, QuaternionRotation):
            sub = "rotation.quaternion"
            return OrientedBox.from_quaternion(box.center, box.extents, rot.quaternion)
        if isinstance(rot, MatrixRotation):
            sub = "rotation.matrix"
            return OrientedBox.from_matrix(box.center, box.extents, rot.matrix)
        if isinstance(rot, YawRotation):
            sub = "rotation.yaw"
            return OrientedBox.from_yaw(box.center, box.extents, rot.yaw, up=rot.up)
    except ValueError as exc:
        msg = str(exc)
        # geometry names the argument in backquotes: `extents`, `center`, `rotation`, ...
        for name in ("extents", "center"):
            if f"`{name}`" in msg:
                sub = name
        raise InvalidInputError(f"{field}.{sub}: {msg}", f"{field}.{sub}") from None
    raise InvalidInputError(f"{field}.rotation: unsupported rotation", f"{field}.rotation")


def _geometry_error(exc: ValueError, field: str, names: dict[str, str], default: str) -> InvalidInputError:
    """The 422 of a geometry ValueError: geometry names its argument in backquotes, ``names``
    maps those onto the request's sub-fields."""
    msg = str(exc)
    sub = next((ours for theirs, ours in names.items() if f"`{theirs}`" in msg), default)
    return InvalidInputError(f"{field}.{sub}: {msg}", f"{field}.{sub}")


def _scan2cad_box(box: Scan2CADBox, field: str) -> OrientedBox:
    try:
        return OrientedBox.from_scan2cad(box.trs.model_dump(), box.bbox, box.center)
    except ValueError as exc:
        names = {n: n for n in ("trs.rotation", "trs.scale", "trs.translation", "bbox", "center")}
        raise _geometry_error(exc, field, names, "trs") from None


def _world_axis_box(box: WorldAxisBox, field: str) -> OrientedBox:
    """Sizes along the world axes -> box-frame extents [x, y (up), z]: for a z-up world the
    box's Y is the world's Z and its Z the world's -Y (``OrientedBox.from_yaw``)."""
    if not all(math.isfinite(v) and v > 0 for v in box.size):
        raise InvalidInputError(f"{field}.size must be 3 finite sizes > 0, got {box.size}", f"{field}.size")
    dx, dy, dz = box.size
    extents = [dx, dz, dy] if box.up == "z" else [dx, dy, dz]
    try:
        return OrientedBox.from_yaw(box.center, extents, box.heading, up=box.up)
    except ValueError as exc:
        raise _geometry_error(exc, field, {"extents": "size", "center": "center", "yaw": "heading"},
                              "size") from None


def voxel_query(obj: VoxelObject, spec: GridSpec, field: str) -> QueryGrid:
    """Returns the grid of a voxel query object."""
    r = spec.resolution
    if obj.resolution != r:
        raise InvalidInputError(
            f"{field}.resolution: the index uses {r}^3 grids, got resolution {obj.resolution}",
            f"{field}.resolution",
        )
    v = obj.voxels
    if isinstance(v, DenseVoxels):
        try:
            dense = np.asarray(v.dense, dtype=np.int64)
        except OverflowError:
            raise InvalidInputError(f"{field}.voxels.dense values must be 0 or 1", f"{field}.voxels.dense") from None
        except ValueError:
            dense = None  # ragged nested lists
        if dense is None or dense.shape != (r, r, r):
            shape = None if dense is None else dense.shape
            raise InvalidInputError(
                f"{field}.voxels.dense must have shape ({r}, {r}, {r}), got {shape or 'ragged lists'}",
                f"{field}.voxels.dense",
            )
        if dense.size and (dense.min() < 0 or dense.max() > 1):
            raise InvalidInputError(f"{field}.voxels.dense values must be 0 or 1", f"{field}.voxels.dense")
        occ = dense.astype(bool)
    elif isinstance(v, SparseVoxels):
        try:
            idx = np.asarray(v.indices, dtype=np.int64).reshape(-1, 3)
        except OverflowError:  # beyond int64: out of range all the same
            idx = np.full((1, 3), -1, dtype=np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= r):
            raise InvalidInputError(
                f"{field}.voxels.indices must lie in [0, {r}) on every axis", f"{field}.voxels.indices"
            )
        occ = np.zeros((r, r, r), dtype=bool)
        occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    elif isinstance(v, PackedVoxels):
        raw = _decode_b64(v.packed, f"{field}.voxels.packed")
        if len(raw) != r**3 // 8:
            raise InvalidInputError(
                f"{field}.voxels.packed must decode to {r**3 // 8} bytes (np.packbits of a {r}^3 "
                f"grid), got {len(raw)}",
                f"{field}.voxels.packed",
            )
        occ = np.unpackbits(np.frombuffer(raw, dtype=np.uint8)).view(bool).reshape(r, r, r)  # 0/1 bytes
    else:  # pragma: no cover - the schema admits nothing else
        raise InvalidInputError(f"{field}.voxels: unsupported encoding", f"{field}.voxels")
    if not occ.any():
        raise InvalidInputError(f"{field}.voxels: the grid is empty (no occupied voxel)", f"{field}.voxels")

    box = to_box(obj.box, f"{field}.box") if obj.box is not None else None
    if obj.scale is not None:
        if not all(math.isfinite(x) and x > 0 for x in obj.scale):
            raise InvalidInputError(f"{field}.scale must be 3 finite numbers > 0, got {obj.scale}", f"{field}.scale")
        scale, source = scale_vector(obj.scale), f"{field}.scale"
    elif box is not None:
        scale, source = scale_vector(box.extents), f"{field}.box"
    else:
        raise InvalidInputError(f"{field}.scale is required when no box is given", f"{field}.scale")
    if not np.all(scale > 0):  # a ratio beyond float32 (1e-320 against 1) underflows to 0
        raise InvalidInputError(f"{source}: the proportions are too extreme (a ratio over 1e38 between "
                                f"axes)", source)
    if box is None:
        # the grid's own frame: centred, unit diagonal (extents = scale), no rotation
        return QueryGrid(occupancy=occ, scale=scale, box=OrientedBox(np.zeros(3), scale.astype(np.float64), np.eye(3)),
                         metric=False)
    return QueryGrid(occupancy=occ, scale=scale, box=box)


def _file_array(part: FilePart, field: str) -> np.ndarray:
    """The array of a file part (decoded by service.bodies.resolve_files)."""
    if part.array is None:
        raise InvalidInputError(f"{field}: file parts are read from a multipart/form-data body only", field)
    return part.array


def _decode_xyz(points, max_points: int, field: str) -> np.ndarray:
    """(N, 3) float64 of a list of [x, y, z], base64 float32 triples or a decoded file part;
    ``field`` names them."""
    if isinstance(points, FilePart):
        sub = f"{field}.file"
        pts = _file_array(points, sub)
    elif isinstance(points, Base64Points):
        sub = f"{field}.base64"
        raw = _decode_b64(points.base64, sub)
        if len(raw) % 12:
            raise InvalidInputError(
                f"{sub} must decode to a multiple of 12 bytes (float32 x, y, z), got {len(raw)}", sub
            )
        pts = np.frombuffer(raw, dtype="<f4").reshape(-1, 3).astype(np.float64)
    else:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        sub = field
    if len(pts) == 0:
        raise InvalidInputError(f"{sub} holds no point", sub)
    if len(pts) > max_points:
        raise LimitExceededError(
            f"{sub} holds {len(pts)} points, more than CADRET_MAX_POINTS = {max_points}", sub
        )
    if not np.all(np.isfinite(pts)):
        raise InvalidInputError(f"{sub} contains NaN or infinite coordinates", sub)
    return pts


def object_points(obj, max_points: int, field: str) -> np.ndarray | None:
    """Returns the (N, 3) world points a request object carries (a points object's points, a
    mesh object's vertices), None for a voxel object; InvalidInputError naming the field."""
    if isinstance(obj, PointsObject):
        return _decode_xyz(obj.points, max_points, f"{field}.points")
    if isinstance(obj, MeshObject):
        return _decode_xyz(obj.mesh.vertices, max_points, f"{field}.mesh.vertices")
    return None


def points_query(obj: PointsObject, spec: GridSpec, max_points: int, field: str,
                 min_points: int = 1) -> QueryGrid:
    """Returns the grid of a points + box query object (crop + voxelise in the box frame)."""
    pts = _decode_xyz(obj.points, max_points, f"{field}.points")
    box = to_box(obj.box, f"{field}.box")
    local = crop_points(pts, box, spec)
    if len(local) < max(1, min_points):
        raise InvalidInputError(
            f"{field}: {len(local)} of {len(pts)} points lie inside the box (+ padding), fewer than "
            f"the {max(1, min_points)} a crop needs (CADRET_MIN_POINTS)", f"{field}.points"
        )
    grid = voxelize_crop(pts, box, spec)
    return QueryGrid(occupancy=grid.occupancy, scale=grid.scale, box=box,
                     warnings=box_fill_warnings(local, box.extents, f"{field}.box"))


FILL_WARNING = 0.5
"""Below this share of a box axis spanned by its points, the box is likely given in the wrong
axis order (e.g. world-order sizes as box-frame extents with ``up: "z"``)."""


def box_fill_warnings(local: np.ndarray, extents: np.ndarray, field: str) -> tuple[str, ...]:
    """Returns a warning per box axis that the points inside the box span less than
    FILL_WARNING of (2nd to 98th percentile, on at most 8,192 evenly strided points)."""
    half = np.asarray(extents) / 2
    inside = local[np.all(np.abs(local) <= half, axis=1)]
    if len(inside) < 20:
        return ()
    sample = inside[:: max(1, len(inside) // 8192)]
    lo, hi = np.percentile(sample, [2, 98], axis=0)
    fill = (hi - lo) / np.asarray(extents)
    return tuple(
        f"{field}: the points span only {fill[a]:.0%} of the box's {name} extent; box extents are "
        f"[x, y (up), z] in the box frame: for sizes along the world axes use "
        f"{{\"center\", \"size\", \"heading\", \"up\"}}"
        for a, name in enumerate(("x", "y (up)", "z")) if fill[a] < FILL_WARNING
    )


def mesh_query(obj: MeshObject, spec: GridSpec, max_points: int, field: str, min_points: int = 1) -> QueryGrid:
    """Returns the grid of a mesh + box object: its surface sampled in the box at the training
    crops' density (``geometry.crop_mesh_points``), then voxelised in the box frame."""
    vertices = _decode_xyz(obj.mesh.vertices, max_points, f"{field}.mesh.vertices")
    sub = f"{field}.mesh.faces"
    if isinstance(obj.mesh.faces, Base64Faces):
        raw = _decode_b64(obj.mesh.faces.base64, f"{sub}.base64")
        if len(raw) % 12:
            raise InvalidInputError(f"{sub}.base64 must decode to a multiple of 12 bytes (int32 i, j, k), "
                                    f"got {len(raw)}", f"{sub}.base64")
        faces = np.frombuffer(raw, dtype="<i4").reshape(-1, 3).astype(np.int64)
    elif isinstance(obj.mesh.faces, FilePart):
        faces = _file_array(obj.mesh.faces, f"{sub}.file")
    else:
        try:
            faces = np.asarray(obj.mesh.faces, dtype=np.int64).reshape(-1, 3)
        except OverflowError:
            raise InvalidInputError(f"{sub}: vertex indices must lie in [0, {len(vertices)})", sub) from None
    if len(faces) == 0:
        raise InvalidInputError(f"{sub} holds no triangle", sub)
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InvalidInputError(f"{sub}: vertex indices must lie in [0, {len(vertices)})", sub)
    box = to_box(obj.box, f"{field}.box")
    try:
        local = crop_mesh_points(SimpleNamespace(vertices=vertices, faces=faces), box, spec,
                                 density=CROP_SAMPLE_DENSITY, seed=0, max_samples=max_points)
    except ValueError as exc:  # only the sample count is left to fail here
        raise LimitExceededError(f"{field}.mesh: {exc} (CADRET_MAX_POINTS); send the part of the mesh "
                                 "near the box", f"{field}.mesh") from None
    if len(local) < max(1, min_points):
        raise InvalidInputError(
            f"{field}: the mesh gives {len(local)} surface samples inside the box (+ padding), fewer "
            f"than the {max(1, min_points)} a crop needs (CADRET_MIN_POINTS)", f"{field}.mesh"
        )
    grid = voxelize_points(local, box.extents, spec)
    return QueryGrid(occupancy=grid.occupancy, scale=grid.scale, box=box,
                     warnings=box_fill_warnings(local, box.extents, f"{field}.box"))


def query_grid(obj, spec: GridSpec, max_points: int, field: str, min_points: int = 1) -> QueryGrid:
    """Returns the grid of any request object."""
    if isinstance(obj, VoxelObject):
        return voxel_query(obj, spec, field)
    if isinstance(obj, MeshObject):
        return mesh_query(obj, spec, max_points, field, min_points)
    return points_query(obj, spec, max_points, field, min_points)


def search_filters(body: RetrieveRequest, index, version: str) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Returns (allowed rows or None, excluded rows or None) of a request's filters on ``index``.

    Raises:
        InvalidInputError: a category that is unknown, or has no CAD in the index.
    """
    allowed = None
    if body.categories is not None:
        known = index.categories()
        synsets = []
        for i, name in enumerate(body.categories):
            field = f"categories[{i}]"
            try:
                synset = resolve_category(name)
            except ValueError as exc:
                raise InvalidInputError(f"{field}: {exc}", field) from None
            if synset not in known:
                raise InvalidInputError(f"{field}: no CAD of category {name!r} ({synset}) in index {version}", field)
            synsets.append(synset)
        allowed = index.rows_for_synsets(synsets)
    excluded = index.rows_for_ids(body.exclude) if body.exclude else None
    return allowed, excluded


def ranked_matches(index, headings: list[QueryGrid], turns: tuple[int, ...], ranked: Ranked,
                   min_score: float, box_scales=BOX_SEARCH[1]) -> list[dict]:
    """Returns an object's matches {cad_id, synset, category, score, similarity, geometry,
    heading_turns, box_scale, rank, transform}, those scoring under ``min_score`` dropped; each
    transform places the CAD in the box turned and scaled (``box_scales``) as it matched."""
    out = []
    records = index.records
    matrices = {}  # each (heading, box) pair's box, once
    geometry = [None if np.isnan(g) else g for g in ranked.geometry.tolist()]
    for row, h, b, score, sim, geo in zip(ranked.rows.tolist(), ranked.heading.tolist(), ranked.box.tolist(),
                                          ranked.score.tolist(), ranked.similarity.tolist(), geometry,
                                          strict=True):
        if score < min_score:
            continue
        rec = records[row]
        if (h, b) not in matrices:
            matrices[h, b] = headings[h].box_matrix if b == 0 else headings[h].resized_box(box_scales[b]).matrix()
        out.append({"cad_id": rec.cad_id, "synset": rec.synset, "category": rec.category,
                    "score": score, "similarity": sim, "geometry": geo, "heading_turns": turns[h],
                    "box_scale": [float(v) for v in box_scales[b]], "rank": len(out) + 1,
                    "transform": (matrices[h, b] @ index.unit_boxes[row]).tolist()})
    return out


@dataclass(frozen=True)
class Limits:
    """The per-request limits (CADRET_MAX_OBJECTS, CADRET_MAX_TOP_K, CADRET_MAX_POINTS)."""

    max_objects: int
    max_top_k: int
    max_points: int
    min_points: int = 1

    @classmethod
    def from_settings(cls, settings) -> Limits:
        return cls(settings.max_objects, settings.max_top_k, settings.max_points, settings.min_points)


def check_limits(request: RetrieveRequest, limits: Limits) -> None:
    """Raises LimitExceededError naming the field when a request exceeds ``limits``."""
    if len(request.objects) > limits.max_objects:
        raise LimitExceededError(
            f"objects: {len(request.objects)} objects, more than CADRET_MAX_OBJECTS = {limits.max_objects}",
            "objects",
        )
    if request.top_k > limits.max_top_k:
        raise LimitExceededError(
            f"top_k: {request.top_k} is more than CADRET_MAX_TOP_K = {limits.max_top_k}", "top_k"
        )


# (encoder, occupancy (Q, R, R, R) bool, scale (Q, 3) float32, what to search)
#   -> (embeddings (Q, E), scores (Q, k), rows (Q, k)); MicroBatcher.embed is one
EmbedAndSearch = Callable[[object, np.ndarray, np.ndarray, SearchParams],
                          Awaitable[tuple[np.ndarray, np.ndarray, np.ndarray]]]


async def retrieve(request: RetrieveRequest, serving, embed_and_search: EmbedAndSearch,
                   limits: Limits, confidence=None) -> dict:
    """Answers a validated /retrieve request: the RetrieveResponse as plain dicts.

    Every object is embedded under each heading of ``request.heading_search`` in one encoder
    batch and searched with one FAISS call; its candidates are then ranked (``rank_object``).

    Args:
        request: the validated body.
        serving: the index snapshot (``service.state.ServingIndex``) answering every object, so
            one response comes from one index version.
        embed_and_search: embeds the query grids and searches ``serving.index``.
        limits: the request limits.
        confidence: top-match geometry -> confidence in [0, 1] (``model.calibration``);
            None: the geometry itself.

    Raises:
        ServiceError: every client mistake (4xx, naming the field).
    """
    check_limits(request, limits)
    allowed, excluded = search_filters(request, serving.index, serving.version)
    spec = GridSpec(resolution=serving.manifest.resolution, padding=serving.manifest.padding)

    def grids() -> list[QueryGrid]:
        return [query_grid(obj, spec, limits.max_points, f"objects[{i}]", limits.min_points)
                for i, obj in enumerate(request.objects)]

    # cropping 100k points costs milliseconds: keep it off the event loop when points come
    has_points = any(isinstance(o, PointsObject | MeshObject) for o in request.objects)
    queries = await asyncio.to_thread(grids) if has_points else grids()
    turns = HEADING_TURNS[request.heading_search]
    headings = [q.turned(k) for q in queries for k in turns]  # object-major, H per object
    occ = np.stack([h.occupancy for h in headings])  # (Q H, R, R, R)
    scale = np.stack([h.scale for h in headings]).astype(np.float32)  # (Q H, 3)
    ranking = Ranking(request.top_k, request.rerank, box_scales=BOX_SEARCH[request.box_search],
                      floor_layers=floor_layers(serving.manifest.padding),
                      size_tau=SIZE_TAU if request.real_size else None)
    sized = any(q.metric_size() is not None for q in queries)
    search = SearchParams(serving.index, candidate_pool(ranking, sized), allowed, excluded)
    emb, _, rows = await embed_and_search(serving.encoder, occ, scale, search)
    n = len(turns)
    results = []
    for i, query in enumerate(queries):
        part = slice(i * n, (i + 1) * n)
        own = headings[part]
        size = query.metric_size()
        ranked = rank_candidates(serving.index, np.stack([h.occupancy for h in own]),
                                 np.stack([h.scale for h in own]), emb[part], rows[part], ranking, size)
        results.append({
            "matches": ranked_matches(serving.index, own, turns, ranked, request.min_score, ranking.box_scales),
            "confidence": object_confidence(ranked, confidence),
            "warnings": list(query.warnings) + size_warnings(query, request, f"objects[{i}].box"),
        })
    return {"index_version": serving.version, "results": results}


def size_warnings(query: QueryGrid, request: RetrieveRequest, field: str) -> list[str]:
    """A warning when the object's box is real but too small or large to be read in metres."""
    if not (request.real_size and request.rerank > 0 and query.metric) or query.metric_size() is not None:
        return []
    size = float(np.linalg.norm(query.box.extents))
    return [f"{field}: the box is {size:.4g} across, outside the {SIZE_RANGE[0]}-{SIZE_RANGE[1]} m "
            f"of real objects, so CAD sizes were not compared; send coordinates in metres, or "
            f"`real_size: false` to silence this"]


def object_confidence(ranked: Ranked, calibrate=None) -> float:
    """Returns the confidence of an object's top match: its re-rank geometry (the cosine where
    the index holds no grids) mapped through ``calibrate``; 0 without a match."""
    if ranked.rows.size == 0:
        return 0.0
    top = float(ranked.geometry[0])
    if np.isnan(top):
        top = float(ranked.score[0])
    return float(calibrate(top)) if calibrate is not None else top
