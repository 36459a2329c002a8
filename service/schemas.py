"""Pydantic models of the HTTP API (the only place pydantic models are used).

Static bounds are declared with ``Field(...)``; the configurable limits (``CADRET_MAX_OBJECTS``,
``CADRET_MAX_POINTS``, ``CADRET_MAX_TOP_K``) are checked by the routes against the settings and
answered with the same 422 error shape, naming the field.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, field_validator

from index.rerank import RERANK

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Quat = Annotated[list[float], Field(min_length=4, max_length=4)]
Mat4 = list[list[float]]

# hard ceilings (the settings' limits are at most these)
HARD_MAX_OBJECTS = 4096
HARD_MAX_TOP_K = 10_000
HARD_MAX_RERANK = 1000


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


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


def _list_or_base64(value) -> str | None:
    """Picks the member of a `list | {"base64": ...}` union (points, vertices, faces)."""
    if isinstance(value, list):
        return "list"
    if isinstance(value, dict) or (isinstance(value, BaseModel) and "base64" in type(value).model_fields):
        return "base64"
    return None


# ------------------------------------------------------------------ voxels
class DenseVoxels(_Strict):
    """A dense grid: nested lists [x][y][z] of 0/1 (or booleans), R x R x R."""

    dense: list[list[list[int]]] = Field(description="occupancy indexed [x][y][z], values 0 or 1")


class SparseVoxels(_Strict):
    """The occupied voxels as integer [i, j, k] triples (x, y, z), each in [0, R)."""

    indices: list[Annotated[list[int], Field(min_length=3, max_length=3)]]


class PackedVoxels(_Strict):
    """Base64 of ``np.packbits`` of the C-order [x, y, z] bool grid (R^3 / 8 bytes)."""

    packed: str


class VoxelObject(_Strict):
    """A query given as a voxel grid in its box frame (the project's normalisation).

    Without ``box`` the match transforms place the CAD in the grid's own frame: the box
    centred at the origin with extents ``scale`` (unit diagonal) and no rotation.
    """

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
    quaternion: Quat = Field(description="unit quaternion [w, x, y, z] (normalised here)")


class MatrixRotation(_Strict):
    matrix: Annotated[list[Vec3], Field(min_length=3, max_length=3)] = Field(
        description="3x3 rotation, columns = box axes in world coordinates"
    )


class YawRotation(_Strict):
    yaw: float = Field(description="radians, right-handed about the world up axis")
    up: Literal["y", "z"] = Field("y", description="world up axis (box +Y maps onto it)")


class Box(_Strict):
    """An oriented box in world coordinates: centre, full extents and rotation."""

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
    translation: Vec3
    rotation: Quat = Field(description="quaternion [w, x, y, z] (normalised here)")
    scale: Vec3 = Field(description="per-axis scale of the CAD, all > 0")


class Scan2CADBox(_Strict):
    """A Scan2CAD alignment: the box ``T R S (center + bbox * [-1, 1]^3)`` of a CAD placed by
    its ``trs`` (the CAD frame: +Y up, -Z front), as in full_annotations.json."""

    trs: Scan2CADTrs
    bbox: Vec3 = Field(description="half extents of the CAD box in the CAD frame")
    center: Vec3 = Field(description="centre of the CAD box in the CAD frame")


class WorldAxisBox(_Strict):
    """A detector-style box (VoteNet, ScanNet tools): sizes along the world axes at heading 0,
    turned by ``heading`` radians about the world up axis."""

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

    base64: str


class PointsObject(_Strict):
    """A query given as world points (e.g. scan vertices) and the object's oriented box.

    The service crops the points to the box (+2 voxels of padding) and voxelises them with
    the same code as training.
    """

    points: Annotated[
        Annotated[list[Vec3], Tag("list")] | Annotated[Base64Points, Tag("base64")],
        Discriminator(
            _list_or_base64,
            custom_error_type="points_kind",
            custom_error_message="must be a list of [x, y, z] or {'base64': ...}",
        ),
    ] = Field(description="world points: [[x, y, z], ...] or {'base64': float32 LE xyz}")
    box: AnyBox = Field(description="the object's box: {center, extents, rotation}, a Scan2CAD "
                        "{trs, bbox, center}, or a world-axis {center, size, heading, up}")


class Base64Faces(_Strict):
    """Triangles as base64 of little-endian int32 vertex-index triples (12 bytes per face)."""

    base64: str


class MeshBody(_Strict):
    vertices: Annotated[
        Annotated[list[Vec3], Tag("list")] | Annotated[Base64Points, Tag("base64")],
        Discriminator(_list_or_base64, custom_error_type="points_kind",
                      custom_error_message="must be a list of [x, y, z] or {'base64': ...}"),
    ] = Field(description="world vertices: [[x, y, z], ...] or {'base64': float32 LE xyz}")
    faces: Annotated[
        Annotated[list[Annotated[list[int], Field(min_length=3, max_length=3)]], Tag("list")]
        | Annotated[Base64Faces, Tag("base64")],
        Discriminator(_list_or_base64, custom_error_type="faces_kind",
                      custom_error_message="must be a list of [i, j, k] or {'base64': ...}"),
    ] = Field(description="triangles as vertex indices: [[i, j, k], ...] or {'base64': int32 LE}")


class MeshObject(_Strict):
    """A query given as a mesh (e.g. the fused scan mesh around the object) and its box. Its
    surface is sampled in the box at the density of the training crops, so the grid looks like
    what the encoder was trained on; sparse point clouds give sparser grids."""

    mesh: MeshBody
    box: AnyBox = Field(description="the object's box (any box form)")


VoxelObject.model_rebuild()


# ------------------------------------------------------------------ request
class RetrieveRequest(_Strict):
    """A batch of scanned objects to match against the CAD index."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"objects": [{"points": [[0.1, 0.2, 0.0], [0.3, 0.1, 0.4], [0.2, 0.35, 0.8]],
                      "box": {"center": [0.2, 0.2, 0.4], "size": [0.5, 0.45, 0.85], "heading": 0.3, "up": "z"}}],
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
    min_score: float = Field(
        0.0, ge=0.0, le=1.0, description="drop matches whose `score` is below this threshold"
    )

    @field_validator("heading_search", mode="before")
    @classmethod
    def _an_integer(cls, value):
        # a Literal of ints would take True for 1 and "4" for 4
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"must be the integer 1, 2 or 4, got {value!r}")
        return value


# ------------------------------------------------------------------ response
class Match(BaseModel):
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
    rank: int = Field(description="1-based rank")
    transform: Mat4 = Field(
        description="4x4 row-major matrix taking normalised CAD coordinates into the query's "
        "box (world) frame; for voxel queries without a box, into the grid's own frame"
    )


class ObjectResult(BaseModel):
    matches: list[Match]
    confidence: float = Field(
        description="how likely the top match is right, in [0, 1], calibrated on the validation "
        "split (docs/RESULTS.md): junk crops and empty-looking grids come out low"
    )
    warnings: list[str] = Field(default_factory=list, description="input that looks suspicious")


class RetrieveResponse(BaseModel):
    index_version: str = Field(description="the index version that answered every object")
    results: list[ObjectResult]


class IndexInfo(BaseModel):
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
    cad_root: str | None = Field(None, description="new CAD folder, under CADRET_ALLOWED_ROOTS")
    checkpoint: str | None = Field(None, description="new checkpoint folder, under CADRET_ALLOWED_ROOTS")
    index_type: Literal["auto", "flat", "hnsw", "ivf"] | None = None


class JobInfo(BaseModel):
    id: str
    status: Literal["queued", "running", "succeeded", "failed"]
    stage: str
    done: int
    total: int
    error: str | None = None
    version: str | None = Field(None, description="the new index version once swapped in")
    created: str
    finished: str | None = None


class ErrorBody(BaseModel):
    status: int
    code: str
    message: str
    field: str | None = Field(None, description="the request field at fault, e.g. 'objects[0].box.extents'")


class ErrorResponse(BaseModel):
    error: ErrorBody
