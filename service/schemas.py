"""Pydantic models of the HTTP API (the only place pydantic models are used).

Static bounds are declared with ``Field(...)``; the configurable limits (``CADRET_MAX_OBJECTS``,
``CADRET_MAX_POINTS``, ``CADRET_MAX_TOP_K``) are checked by the routes against the settings and
answered with the same 422 error shape, naming the field.
"""

from __future__ import annotations

import base64
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Discriminator, Field, PrivateAttr, Tag, field_validator

from index.rerank import RERANK, SIZE_RANGE

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Quat = Annotated[list[float], Field(min_length=4, max_length=4)]
Mat4 = list[list[float]]

# hard ceilings (the settings' limits are at most these)
HARD_MAX_OBJECTS = 4096
HARD_MAX_TOP_K = 10_000
HARD_MAX_RERANK = 1000


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _examples(*examples: dict, strict: bool = True) -> ConfigDict:
    """Returns a model config carrying OpenAPI ``examples`` (tests/service/test_openapi.py
    validates each against its model and sends the request ones to a real service)."""
    return ConfigDict(json_schema_extra={"examples": list(examples)}, **({"extra": "forbid"} if strict else {}))


def _packed_example() -> str:
    """Base64 of the bit-packed 32^3 grid of a solid block (a real `packed` value, 4,096 bytes)."""
    grid = np.zeros((32, 32, 32), dtype=bool)
    grid[6:26, 2:30, 8:24] = True
    return base64.b64encode(np.packbits(grid.reshape(-1)).tobytes()).decode()


def _float32_example(rows: list[list[float]]) -> str:
    return base64.b64encode(np.asarray(rows, dtype="<f4").tobytes()).decode()


# example values shared by several models' examples
# 27 points around the centre of _EX_BOX (a crop needs CADRET_MIN_POINTS = 20)
_EX_POINTS = [[round(0.2 + dx, 2), round(0.2 + dy, 2), round(0.4 + dz, 2)]
              for dx in (-0.1, 0.0, 0.1) for dy in (-0.1, 0.0, 0.1) for dz in (-0.2, 0.0, 0.2)]
_EX_BOX = {"center": [0.2, 0.2, 0.4], "size": [0.5, 0.45, 0.85], "heading": 0.3, "up": "z"}
_EX_TRANSFORM = [[0.9553, 0.0, 0.2557, 0.2051], [0.2955, 0.0, -0.8267, 0.1835],
                 [0.0, 1.1486, 0.0, 0.3885], [0.0, 0.0, 0.0, 1.0]]


def _key_discriminator(*keys: str):
    """Returns a discriminator choosing the union member by which key the object carries."""

    def pick(value) -> str | None:
        for key in keys:
            if isinstance(value, dict) and key in value:
                return key
            if isinstance(value, BaseModel) and key in type(value).model_fields:
                return key
        return None

    return Discriminator(
        pick,
        custom_error_type="missing_kind",
        custom_error_message=f"must be an object with one of the keys {list(keys)}",
    )


def _array_form(value) -> str | None:
    """Picks the member of a `list | {"base64": ...} | {"file": ...}` union (points, vertices, faces)."""
    if isinstance(value, list):
        return "list"
    if isinstance(value, dict):
        return "file" if "file" in value else "base64"
    if isinstance(value, BaseModel):
        return "file" if isinstance(value, FilePart) else "base64"
    return None


class FilePart(_Strict):
    """An array sent as a file part of a multipart/form-data body, named by its part name: a PLY
    (binary or ASCII; its vertices, or its faces for `faces`), an NPY of shape (N, 3), or raw
    little-endian float32 x, y, z triples (int32 i, j, k for `faces`)."""

    model_config = _examples({"file": "scan"})

    file: str = Field(min_length=1, description="the name of the multipart file part")
    # the decoded (N, 3) array, set by service.bodies.resolve_files before the query runs
    _array: object = PrivateAttr(None)

    @property
    def array(self):
        return self._array


# ------------------------------------------------------------------ voxels
class DenseVoxels(_Strict):
    """A dense grid: nested lists [x][y][z] of 0/1 (or booleans), R x R x R."""

    model_config = _examples({"dense": [[[0, 0], [0, 1]], [[1, 1], [0, 1]]]})  # 2^3 for brevity; R^3 served

    dense: list[list[list[int]]] = Field(description="occupancy indexed [x][y][z], values 0 or 1")


class SparseVoxels(_Strict):
    """The occupied voxels as integer [i, j, k] triples (x, y, z), each in [0, R)."""

    model_config = _examples({"indices": [[10, 4, 12], [10, 5, 12], [11, 5, 12], [11, 6, 13]]})

    indices: list[Annotated[list[int], Field(min_length=3, max_length=3)]]


class PackedVoxels(_Strict):
    """Base64 of ``np.packbits`` of the C-order [x, y, z] bool grid (R^3 / 8 bytes)."""

    model_config = _examples({"packed": _packed_example()})

    packed: str


class VoxelObject(_Strict):
    """A query given as a voxel grid in its box frame (the project's normalisation).

    Without ``box`` the match transforms place the CAD in the grid's own frame: the box
    centred at the origin with extents ``scale`` (unit diagonal) and no rotation.
    """

    model_config = _examples(
        {"voxels": {"indices": [[10, 4, 12], [10, 5, 12], [11, 5, 12], [11, 6, 13]]}, "resolution": 32,
         "scale": [0.55, 0.65, 0.52]},
        {"voxels": {"packed": _packed_example()}, "resolution": 32,
         "box": {"center": [1.2, 0.4, 2.0], "extents": [0.6, 0.9, 0.5], "rotation": {"yaw": 1.1, "up": "y"}}},
    )

    voxels: Annotated[
        Annotated[DenseVoxels, Tag("dense")]
        | Annotated[SparseVoxels, Tag("indices")]
        | Annotated[PackedVoxels, Tag("packed")],
        _key_discriminator("dense", "indices", "packed"),
    ]
    resolution: int = Field(32, strict=True, description="grid side R; must equal the index's resolution")
    scale: Vec3 | None = Field(
        None,
        description="box proportions extents / ||extents|| (normalised here); "
        "may be omitted when `box` is given",
    )
    box: AnyBox | None = Field(None, description="optional box the transforms place the CAD into")


# ------------------------------------------------------------------ boxes
class QuaternionRotation(_Strict):
    model_config = _examples({"quaternion": [0.9888, 0.0, 0.1494, 0.0]})

    quaternion: Quat = Field(description="unit quaternion [w, x, y, z] (normalised here)")


class MatrixRotation(_Strict):
    model_config = _examples({"matrix": [[0.955336489, 0.0, 0.295520207], [0.0, 1.0, 0.0], [-0.295520207, 0.0, 0.955336489]]})

    matrix: Annotated[list[Vec3], Field(min_length=3, max_length=3)] = Field(
        description="3x3 rotation, columns = box axes in world coordinates"
    )


class YawRotation(_Strict):
    model_config = _examples({"yaw": 0.3, "up": "z"}, {"yaw": -1.2, "up": "y"})

    yaw: float = Field(description="radians, right-handed about the world up axis")
    up: Literal["y", "z"] = Field("y", description="world up axis (box +Y maps onto it)")


class Box(_Strict):
    """An oriented box in world coordinates: centre, full extents and rotation."""

    model_config = _examples(
        {"center": [0.2, 0.2, 0.4], "extents": [0.5, 0.85, 0.45], "rotation": {"yaw": 0.3, "up": "z"}},
        {"center": [1.2, 0.4, 2.0], "extents": [0.6, 0.9, 0.5], "rotation": {"quaternion": [0.9888, 0.0, 0.1494, 0.0]}},
    )

    center: Vec3
    extents: Vec3 = Field(description="full extents (not half), all > 0")
    rotation: Annotated[
        Annotated[QuaternionRotation, Tag("quaternion")]
        | Annotated[MatrixRotation, Tag("matrix")]
        | Annotated[YawRotation, Tag("yaw")],
        _key_discriminator("quaternion", "matrix", "yaw"),
    ] = Field(
        default_factory=lambda: QuaternionRotation(quaternion=[1.0, 0.0, 0.0, 0.0])
    )


class Scan2CADTrs(_Strict):
    model_config = _examples({"translation": [1.92, 3.05, 0.41], "rotation": [0.6992, 0.6992, 0.1057, 0.1057],
                              "scale": [0.81, 0.95, 0.74]})

    translation: Vec3
    rotation: Quat = Field(description="quaternion [w, x, y, z] (normalised here)")
    scale: Vec3 = Field(description="per-axis scale of the CAD, all > 0")


class Scan2CADBox(_Strict):
    """A Scan2CAD alignment: the box ``T R S (center + bbox * [-1, 1]^3)`` of a CAD placed by
    its ``trs`` (the CAD frame: +Y up, -Z front), as in full_annotations.json."""

    model_config = _examples({
        "trs": {"translation": [1.92, 3.05, 0.41], "rotation": [0.6992, 0.6992, 0.1057, 0.1057],
                "scale": [0.81, 0.95, 0.74]},
        "bbox": [0.31, 0.45, 0.29], "center": [0.0, 0.01, -0.02],
    })

    trs: Scan2CADTrs
    bbox: Vec3 = Field(description="half extents of the CAD box in the CAD frame")
    center: Vec3 = Field(description="centre of the CAD box in the CAD frame")


class WorldAxisBox(_Strict):
    """A detector-style box (VoteNet, ScanNet tools): sizes along the world axes at heading 0,
    turned by ``heading`` radians about the world up axis."""

    model_config = _examples(_EX_BOX)

    center: Vec3
    size: Vec3 = Field(description="[dx, dy, dz] full sizes along the world x, y, z axes at heading 0")
    heading: float = Field(0.0, description="radians, right-handed about the world up axis")
    up: Literal["y", "z"] = Field("z", description="world up axis")


AnyBox = Annotated[
    Annotated[Box, Tag("extents")] | Annotated[Scan2CADBox, Tag("trs")] | Annotated[WorldAxisBox, Tag("size")],
    _key_discriminator("extents", "trs", "size"),
]


class Base64Points(_Strict):
    """Points as base64 of little-endian float32 x, y, z triples (12 bytes per point)."""

    model_config = _examples({"base64": _float32_example(_EX_POINTS)})

    base64: str


class PointsObject(_Strict):
    """A query given as world points (e.g. scan vertices) and the object's oriented box.

    The service crops the points to the box (+2 voxels of padding) and voxelises them with
    the same code as training.
    """

    model_config = _examples(
        {"points": _EX_POINTS, "box": _EX_BOX},
        {"points": {"base64": _float32_example(_EX_POINTS)},
         "box": {"center": [0.2, 0.2, 0.4], "extents": [0.5, 0.85, 0.45], "rotation": {"yaw": 0.3, "up": "z"}}},
    )

    points: Annotated[
        Annotated[list[Vec3], Tag("list")] | Annotated[Base64Points, Tag("base64")]
        | Annotated[FilePart, Tag("file")],
        Discriminator(
            _array_form,
            custom_error_type="points_kind",
            custom_error_message="must be a list of [x, y, z], {'base64': ...} or {'file': part}",
        ),
    ] = Field(description="world points: [[x, y, z], ...], {'base64': float32 LE xyz} or "
              "{'file': part name} (multipart bodies)")
    box: AnyBox = Field(description="the object's box: {center, extents, rotation}, a Scan2CAD "
                        "{trs, bbox, center}, or a world-axis {center, size, heading, up}")


class Base64Faces(_Strict):
    """Triangles as base64 of little-endian int32 vertex-index triples (12 bytes per face)."""

    model_config = _examples({"base64": base64.b64encode(np.asarray([[0, 1, 2], [0, 2, 3]], "<i4").tobytes()).decode()})

    base64: str


# a tetrahedron inside _EX_BOX
_EX_MESH = {"vertices": [[0.0, 0.0, 0.0], [0.45, 0.05, 0.02], [0.1, 0.4, 0.05], [0.2, 0.2, 0.8]],
            "faces": [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]}


class MeshBody(_Strict):
    model_config = _examples(
        _EX_MESH,
        {"vertices": {"base64": _float32_example(_EX_MESH["vertices"])},
         "faces": {"base64": base64.b64encode(np.asarray(_EX_MESH["faces"], "<i4").tobytes()).decode()}},
    )

    vertices: Annotated[
        Annotated[list[Vec3], Tag("list")] | Annotated[Base64Points, Tag("base64")]
        | Annotated[FilePart, Tag("file")],
        Discriminator(_array_form, custom_error_type="points_kind",
                      custom_error_message="must be a list of [x, y, z], {'base64': ...} or {'file': part}"),
    ] = Field(description="world vertices: [[x, y, z], ...], {'base64': float32 LE xyz} or {'file': part name}")
    faces: Annotated[
        Annotated[list[Annotated[list[int], Field(min_length=3, max_length=3)]], Tag("list")]
        | Annotated[Base64Faces, Tag("base64")] | Annotated[FilePart, Tag("file")],
        Discriminator(_array_form, custom_error_type="faces_kind",
                      custom_error_message="must be a list of [i, j, k], {'base64': ...} or {'file': part}"),
    ] = Field(description="triangles as vertex indices: [[i, j, k], ...], {'base64': int32 LE} or "
              "{'file': part name}")


class MeshObject(_Strict):
    """A query given as a mesh (e.g. the fused scan mesh around the object) and its box. Its
    surface is sampled in the box at the density of the training crops, so the grid looks like
    what the encoder was trained on; sparse point clouds give sparser grids."""

    model_config = _examples({"mesh": _EX_MESH, "box": _EX_BOX})

    mesh: MeshBody
    box: AnyBox = Field(description="the object's box (any box form)")


VoxelObject.model_rebuild()


# ------------------------------------------------------------------ request
class RetrieveRequest(_Strict):
    """A batch of scanned objects to match against the CAD index."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"objects": [{"points": _EX_POINTS, "box": _EX_BOX}],
         "top_k": 5, "heading_search": 4, "rerank": 200, "min_score": 0.0},
        {"objects": [{"voxels": {"indices": [[10, 4, 12], [10, 5, 12], [11, 5, 12]]}, "scale": [0.55, 0.65, 0.52]}],
         "top_k": 3, "categories": ["chair"], "heading_search": 1, "rerank": 0},
    ]})

    objects: list[
        Annotated[
            Annotated[VoxelObject, Tag("voxels")] | Annotated[PointsObject, Tag("points")]
            | Annotated[MeshObject, Tag("mesh")],
            _key_discriminator("voxels", "points", "mesh"),
        ]
    ] = Field(
        min_length=1,
        max_length=HARD_MAX_OBJECTS,
        description="objects to retrieve CADs for (at most CADRET_MAX_OBJECTS, default 64)",
    )
    top_k: int = Field(5, ge=1, le=HARD_MAX_TOP_K, strict=True,
                       description="matches per object (<= CADRET_MAX_TOP_K)")
    categories: list[str] | None = Field(
        None, min_length=1,
        description="restrict matches to these categories (synset ids or names); omit for all",
    )
    exclude: list[str] | None = Field(
        None, description="CAD ids '<synset>/<model_id>' never to return (unknown ids are ignored)"
    )
    heading_search: Literal[1, 2, 4] = Field(
        4,
        description="box headings tried per object: 1 the box as given; 2 also turned 180 degrees "
        "about its up axis; 4 all four quarter turns (X/Z extents swapped on the odd ones). Each "
        "CAD keeps its best heading, reported as `heading_turns`",
    )
    rerank: int = Field(
        RERANK, ge=0, le=HARD_MAX_RERANK, strict=True,
        description="learned candidates (over all headings) re-ranked by the IoU of surface shells times box "
        "proportion agreement (blended with a tenth of the cosine); 0: rank by the embedding "
        "cosine alone",
    )
    box_search: Literal[1, 4] = Field(
        1,
        description="boxes each heading is re-ranked in: 1 the box as given; 4 also 6% tighter "
        "along X, Z and both, for boxes fitted to scanned points, which come out looser than the "
        "object. Each CAD keeps its best box, reported as `box_scale`; only with `rerank` > 0",
    )
    real_size: bool = Field(
        True, strict=True,
        description="compare the size of the object's box, read in metres, with each CAD's real size "
        "where the catalog gives one (a CAD without one counts as its category's median): in the re-ranked "
        "score, and in choosing which learned candidates are re-ranked; with `rerank` > 0 only. Off for a "
        "voxel object sent without a box, for a box whose diagonal lies outside "
        f"{SIZE_RANGE[0]}-{SIZE_RANGE[1]} m (with a warning), and with false: for coordinates in other units",
    )
    min_score: float = Field(
        0.0, ge=0.0, le=1.0, description="drop matches whose `score` is below this threshold"
    )

    @field_validator("heading_search", "box_search", mode="before")
    @classmethod
    def _an_integer(cls, value, info):
        # a Literal of ints would take True for 1 and "4" for 4
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"must be an integer ({info.field_name}: 1, 2 or 4 / 1 or 4), got {value!r}")
        return value


class SceneRequest(RetrieveRequest):
    """A /retrieve body for ``POST /retrieve/scene``: the same objects and options, answered by a
    GLB of each object's top match placed in its box."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"objects": [{"points": [[0.1, 0.2, 0.0], [0.3, 0.1, 0.4], [0.2, 0.35, 0.8]],
                      "box": {"center": [0.2, 0.2, 0.4], "size": [0.5, 0.45, 0.85], "heading": 0.3, "up": "z"}}],
         "include_points": True},
    ]})

    include_points: bool = Field(
        False, strict=True,
        description="also put each distinct point cloud of the request (points objects' points, "
        "mesh objects' vertices) into the scene as a point cloud node",
    )


# ------------------------------------------------------------------ response
_EX_MATCH = {"cad_id": "03001627/6fd5a3b1c2e04f7d8a9b0c1d2e3f4a5b", "synset": "03001627", "category": "chair",
             "score": 0.41, "similarity": 0.86, "geometry": 0.36, "heading_turns": 2,
             "box_scale": [0.94, 1.0, 1.0], "rank": 1, "transform": _EX_TRANSFORM}


class Match(BaseModel):
    model_config = _examples(_EX_MATCH, strict=False)

    cad_id: str = Field(description="'<synset>/<model_id>'")
    synset: str
    category: str
    score: float = Field(
        description="the ranking score in [0, 1], higher is better: when re-ranked 0.9 `geometry` "
        "+ 0.1 `similarity` (clipped to [0, 1]), else `similarity` clipped to [0, 1]"
    )
    similarity: float = Field(description="cosine of the embeddings (at `heading_turns`), in [-1, 1]")
    geometry: float | None = Field(
        None, description="re-rank similarity in [0, 1]: IoU of the query's and the CAD's surface shells times box proportion agreement "
        "(null when not re-ranked)"
    )
    heading_turns: int = Field(
        0, description="quarter turns about the box's up axis at which the CAD matched; "
        "`transform` places the CAD in the box so turned"
    )
    box_scale: list[float] = Field(
        [1.0, 1.0, 1.0], min_length=3, max_length=3,
        description="factors (x, y, z, in the box turned by `heading_turns`) of the box extents the "
        "CAD was re-ranked in (`box_search`); `transform` places the CAD in that box",
    )
    rank: int = Field(description="1-based rank")
    transform: Mat4 = Field(
        description="4x4 row-major matrix taking normalised CAD coordinates into the query's "
        "box (world) frame; for voxel queries without a box, into the grid's own frame"
    )


class ObjectResult(BaseModel):
    model_config = _examples({"matches": [_EX_MATCH], "confidence": 0.79, "warnings": []}, strict=False)

    matches: list[Match]
    confidence: float = Field(
        description="how likely the top match is right, in [0, 1], calibrated on the validation "
        "split (docs/RESULTS.md): junk crops and empty-looking grids come out low"
    )
    warnings: list[str] = Field(default_factory=list, description="input that looks suspicious")


class RetrieveResponse(BaseModel):
    model_config = _examples({
        "index_version": "20261221T124012345678Z-1a2b3c4d",
        "results": [{"matches": [_EX_MATCH], "confidence": 0.79, "warnings": []}],
    }, strict=False)

    index_version: str = Field(description="the index version that answered every object")
    results: list[ObjectResult]


class IndexInfo(BaseModel):
    model_config = _examples({
        "version": "20261221T124012345678Z-1a2b3c4d", "count": 3049, "dimension": 128, "index_type": "flat",
        "categories": {"03001627": {"name": "chair", "count": 412}, "04379243": {"name": "table", "count": 398}},
        "checkpoint": {"content_hash": "77db4172...", "trained": True, "record": {"epochs": 8}},
        "catalog": {"content_hash": "c0ffee12..."}, "build_time": "2026-12-21T12:40:12Z",
        "build_seconds": 212.4, "resolution": 32, "padding": 2, "skipped": [], "pid": 4242,
    }, strict=False)

    version: str
    count: int
    dimension: int
    index_type: str
    categories: dict[str, dict] = Field(description="synset -> {name, count}")
    checkpoint: dict = Field(description="path, content hash and whether it is trained")
    catalog: dict = Field(description="root and content hash of the CAD catalog")
    build_time: str
    build_seconds: float
    resolution: int
    padding: int
    skipped: list[dict]
    pid: int = Field(description="the server process that answered (`cadret serve` runs "
                     "CADRET_PROCESSES of them; each follows the store's CURRENT)")


class RebuildRequest(_Strict):
    model_config = _examples({"cad_root": "/data/cads-2026-12", "checkpoint": "/data/checkpoints/default",
                              "index_type": "hnsw"}, {})

    cad_root: str | None = Field(None, description="new CAD folder, under CADRET_ALLOWED_ROOTS")
    checkpoint: str | None = Field(None, description="new checkpoint folder, under CADRET_ALLOWED_ROOTS")
    index_type: Literal["auto", "flat", "hnsw", "ivf"] | None = None


_EX_VERSION = {"version": "20261221T124012345678Z-1a2b3c4d", "live": True, "pinned": False, "served": True, "count": 3049,
               "checkpoint_hash": "5d41402abc4b2a76", "catalog_hash": "7d793037a0760186", "index_type": "flat",
               "created": "2026-12-21T12:40:12Z", "problem": None}


class VersionEntry(BaseModel):
    model_config = _examples(_EX_VERSION, strict=False)

    version: str
    live: bool = Field(description="the store's CURRENT names it: every process serves it (or is "
                       "loading it, within about CADRET_FOLLOW_INTERVAL_S)")
    pinned: bool = Field(description="pruning keeps it")
    served: bool = Field(description="the process that answered serves it right now")
    count: int | None = None
    checkpoint_hash: str | None = None
    catalog_hash: str | None = None
    index_type: str | None = None
    created: str | None = Field(None, description="build time of the version (ISO 8601 UTC)")
    problem: str | None = Field(None, description="why the version's manifest does not parse")


class VersionList(BaseModel):
    model_config = _examples({"count": 2, "live": "20261221T124012345678Z-1a2b3c4d", "keep": 3, "pid": 4242, "versions": [
        {**_EX_VERSION, "version": "20261220T091500000000Z-9e8d7c6b", "live": False, "served": False, "pinned": True,
         "created": "2026-12-20T09:15:00Z"}, _EX_VERSION]}, strict=False)

    count: int
    live: str | None = Field(description="the version the store's CURRENT names")
    keep: int = Field(description="unpinned versions kept by pruning (the live one included)")
    versions: list[VersionEntry] = Field(description="oldest first")
    pid: int


class RollbackRequest(_Strict):
    model_config = _examples({"version": "20261220T091500000000Z-9e8d7c6b"})

    version: str = Field(description="a version of GET /index/versions", min_length=1, max_length=200)


class RollbackResult(BaseModel):
    model_config = _examples({"version": "20261220T091500000000Z-9e8d7c6b", "previous": "20261221T124012345678Z-1a2b3c4d", "changed": True}, strict=False)

    version: str = Field(description="the version now live")
    previous: str | None = Field(description="the version this process served before")
    changed: bool = Field(description="false when the version was live already")


class SnapshotImported(BaseModel):
    model_config = _examples({"version": {**_EX_VERSION, "live": False, "served": False}, "added": True},
                             strict=False)

    version: VersionEntry
    added: bool = Field(description="false when the store already held this version, same files")


class JobInfo(BaseModel):
    model_config = _examples(
        {"id": "3f2b9c1e", "status": "running", "stage": "embedding", "done": 1024, "total": 3049,
         "error": None, "version": None, "created": "2026-12-21T13:02:11Z", "finished": None},
        {"id": "3f2b9c1e", "status": "succeeded", "stage": "done", "done": 3049, "total": 3049, "error": None,
         "version": "20261221T130544000000Z-5e6f7a8b", "created": "2026-12-21T13:02:11Z",
         "finished": "2026-12-21T13:05:44Z"},
        strict=False,
    )

    id: str
    status: Literal["queued", "running", "succeeded", "failed"]
    stage: str
    done: int
    total: int
    error: str | None = None
    version: str | None = Field(None, description="the new index version once swapped in")
    created: str
    finished: str | None = None


class ErrorDetail(_Strict):
    """One problem of a request that has several."""

    model_config = _examples({"field": "objects[0].box.extents", "message": "List should have at least 3 items"})

    field: str
    message: str
    accepted: list[str] | None = Field(None, description="415 only: the media types or encodings the route reads")
    member: str | None = Field(None, description="snapshot uploads: the archive member at fault")


_EX_ERROR = {"status": 422, "code": "invalid_request", "message": "objects[0].box.extents: List should have at "
             "least 3 items after validation, not 2", "field": "objects[0].box.extents",
             "details": [{"field": "objects[0].box.extents", "message": "List should have at least 3 items "
                          "after validation, not 2"}]}


class ErrorBody(_Strict):
    """What went wrong (service/errors.py): the status again, a stable code, a message naming the
    field, the field, and per-field details when the body has several problems."""

    model_config = _examples(
        _EX_ERROR, {"status": 404, "code": "not_found", "message": "no CAD 03001627/nothing in index "
                    "20261221T124012345678Z-1a2b3c4d", "field": "cad_id"},
    )

    status: int
    code: str = Field(description="stable machine-readable code, e.g. invalid_request, not_found, not_ready")
    message: str
    field: str | None = Field(None, description="the request field at fault, e.g. 'objects[0].box.extents'")
    details: list[ErrorDetail] | None = Field(None, description="every problem found, for request bodies")


class ErrorResponse(_Strict):
    """The body of every 4xx and 5xx answer."""

    model_config = _examples({"error": _EX_ERROR})

    error: ErrorBody


class CadInfo(_Strict):
    """One indexed CAD: its category and the bounding box of its normalised mesh."""

    model_config = _examples({
        "cad_id": "03001627/6fd5a3b1c2e04f7d8a9b0c1d2e3f4a5b", "synset": "03001627",
        "model_id": "6fd5a3b1c2e04f7d8a9b0c1d2e3f4a5b", "category": "chair", "center": [0.0, 0.01, -0.02],
        "extents": [0.5, 0.74, 0.52], "mesh": "/cads/03001627/6fd5a3b1c2e04f7d8a9b0c1d2e3f4a5b/mesh",
        "index_version": "20261221T124012345678Z-1a2b3c4d",
    })

    cad_id: str
    synset: str
    model_id: str
    category: str
    center: list[float] = Field(description="centre of the mesh's bounding box (CAD frame: +Y up, -Z front)")
    extents: list[float] = Field(description="full extents of the mesh's bounding box")
    mesh: str = Field(description="where to download the mesh (OBJ)")
    index_version: str


class LiveInfo(_Strict):
    model_config = _examples({"status": "live", "pid": 4242})

    status: Literal["live"]
    pid: int


class ReadyInfo(_Strict):
    model_config = _examples({"status": "ready", "index_version": "20261221T124012345678Z-1a2b3c4d",
                              "count": 3049, "checkpoint_trained": True, "pid": 4242,
                              "catalog": "current"})

    status: Literal["ready"]
    index_version: str
    count: int
    checkpoint_trained: bool
    pid: int = Field(description="the server process that answered (CADRET_PROCESSES > 1)")
    catalog: str = Field(
        "checked",
        description="the served index against the CAD folder's content: checked (at startup), "
        "checking (after a warm start, CADRET_CATALOG_CHECK=background), current, "
        "changed: ... (a rebuild job builds the new version), check failed: ...")
