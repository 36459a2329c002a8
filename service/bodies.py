"""The body forms of POST /retrieve: JSON, or multipart/form-data with file parts.

A multipart body holds a ``request`` part (the JSON request) and file parts that the request
names, e.g. ``"points": {"file": "scan"}``. A file part is told by its magic bytes: a PLY
(``ply``, binary or ASCII, read by ``readers.ply``), an NPY (``\\x93NUMPY``, read by
``np.load(allow_pickle=False)`` once its header matches the part's length), or else raw
little-endian float32 x, y, z (int32 i, j, k for mesh faces). ``Content-Encoding: gzip`` is
decoded before any of this, by service/body_limit.py.
"""

from __future__ import annotations

import io

import numpy as np
from starlette.datastructures import UploadFile
from starlette.formparsers import MultiPartException, MultiPartParser
from starlette.requests import Request

from readers.ply import PlyData, PlyError, read_ply
from service.errors import InvalidInputError, MalformedBodyError, UnsupportedMediaTypeError
from service.schemas import FilePart, MeshObject, PointsObject, RetrieveRequest

JSON = "application/json"
MULTIPART = "multipart/form-data"
ACCEPTED = (JSON, MULTIPART)
REQUEST_PART = "request"
MAX_PARTS = 1000  # Starlette's default: far more than CADRET_MAX_OBJECTS objects need

PLY_MAGIC = (b"ply\n", b"ply\r\n")
NPY_MAGIC = b"\x93NUMPY"


def body_form(content_type: str | None) -> str:
    """Returns JSON or MULTIPART for a request's Content-Type.

    No Content-Type is read as JSON (the simplest clients send none); ``application/*+json``
    is JSON too.

    Raises:
        UnsupportedMediaTypeError: any other type (415, naming the accepted ones).
    """
    media = (content_type or "").split(";", 1)[0].strip().lower()
    if media in ("", JSON) or (media.startswith("application/") and media.endswith("+json")):
        return JSON
    if media == MULTIPART:
        return MULTIPART
    raise UnsupportedMediaTypeError(
        f"content-type {media!r} is not read here; send one of: {', '.join(ACCEPTED)} (a PLY, NPY or "
        f"raw float32 array goes in a multipart file part named from the JSON request: docs/API.md)",
        "content-type", ACCEPTED,
    )


class _InMemoryParser(MultiPartParser):
    # the body is bounded by CADRET_MAX_BODY_BYTES already: keep file parts in memory, not on disk
    spool_max_size = 1 << 62


async def read_multipart(request: Request, max_bytes: int) -> tuple[bytes, dict[str, bytes]]:
    """Returns (the ``request`` part's bytes, {file part name: bytes}) of a multipart body.

    Parsed by Starlette's multipart parser (python-multipart) from the body stream, which
    service/body_limit.py caps (decoded size included).

    Raises:
        MalformedBodyError: not a readable multipart body (400). InvalidInputError: no
            ``request`` part, a part named twice, or an array part sent without a filename.
    """
    parser = _InMemoryParser(request.headers, request.stream(), max_files=MAX_PARTS, max_fields=MAX_PARTS,
                             max_part_size=max_bytes)
    try:
        form = await parser.parse()
    except MultiPartException as exc:
        raise MalformedBodyError(f"body: not a readable multipart/form-data body ({exc.message})", "body") from None
    try:
        parts: dict[str, bytes | str] = {}
        for name, value in form.multi_items():
            if name in parts:
                raise InvalidInputError(f"{name}: the multipart body holds two parts of this name", name)
            parts[name] = await value.read() if isinstance(value, UploadFile) else value
    finally:
        await form.close()
    request_part = parts.pop(REQUEST_PART, None)
    if request_part is None:
        raise InvalidInputError(
            f"{REQUEST_PART}: a multipart body needs a part named {REQUEST_PART!r} holding the JSON request "
            f"(parts sent: {sorted(parts)})", REQUEST_PART)
    files = {}
    for name, value in parts.items():
        if isinstance(value, str):
            # a part without a filename reaches us as text, its bytes lost to decoding
            raise InvalidInputError(f"{name}: an array part must be sent as a file (with a filename, e.g. "
                                    f"curl -F '{name}=@scan.npy')", name)
        files[name] = value
    raw = request_part.encode() if isinstance(request_part, str) else request_part
    return raw, files


def file_fields(request: RetrieveRequest):
    """Yields the field of every file reference of a request (``objects[0].points.file``, ...)."""
    for _, field, _ in _file_refs(request):
        yield field


def resolve_files(request: RetrieveRequest, files: dict[str, bytes]) -> None:
    """Decodes every file part ``request`` names into the FilePart (``.array``), in place.

    Points and vertices become (N, 3) float64, faces (F, 3) int64; the query checks their
    counts and values as it checks the other forms (service/query.py).

    Raises:
        InvalidInputError: an unknown part name, or a part that is not a readable PLY, an NPY
            of the right shape and dtype, or raw data of a whole number of triples; the field
            is e.g. ``objects[0].points.file``.
    """
    plys: dict[str, PlyData] = {}
    for ref, field, kind in _file_refs(request):
        if ref.file not in files:
            raise InvalidInputError(
                f"{field}: no file part named {ref.file!r} in the body (file parts: {sorted(files)})", field)
        ref._array = _decode(files[ref.file], ref.file, field, kind, plys)


def _file_refs(request: RetrieveRequest):
    """Yields (FilePart, its field, "xyz" | "faces") of every file reference of a request."""
    for i, obj in enumerate(request.objects):
        if isinstance(obj, PointsObject) and isinstance(obj.points, FilePart):
            yield obj.points, f"objects[{i}].points.file", "xyz"
        elif isinstance(obj, MeshObject):
            if isinstance(obj.mesh.vertices, FilePart):
                yield obj.mesh.vertices, f"objects[{i}].mesh.vertices.file", "xyz"
            if isinstance(obj.mesh.faces, FilePart):
                yield obj.mesh.faces, f"objects[{i}].mesh.faces.file", "faces"


def _decode(data: bytes, name: str, field: str, kind: str, plys: dict[str, PlyData]) -> np.ndarray:
    if data.startswith(PLY_MAGIC):
        if name not in plys:
            try:
                plys[name] = read_ply(data, name=f"part {name!r}")
            except PlyError as exc:
                raise InvalidInputError(f"{field}: not a readable PLY ({exc})", field) from None
        ply = plys[name]
        return ply.points if kind == "xyz" else ply.faces
    if data.startswith(NPY_MAGIC):
        return _npy(data, name, field, kind)
    what = "float32 x, y, z" if kind == "xyz" else "int32 i, j, k"
    if len(data) % 12:
        raise InvalidInputError(
            f"{field}: part {name!r} is neither PLY nor NPY, and as raw little-endian {what} its "
            f"{len(data)} bytes are not a multiple of 12", field)
    dtype = "<f4" if kind == "xyz" else "<i4"
    return np.frombuffer(data, dtype=dtype).reshape(-1, 3).astype(np.float64 if kind == "xyz" else np.int64)


def _npy(data: bytes, name: str, field: str, kind: str) -> np.ndarray:
    """An NPY part, its header checked against the part's length before any array is made (a
    header may declare any shape)."""
    handle = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(handle)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read_header(handle)
    except (ValueError, SyntaxError, TypeError) as exc:
        raise InvalidInputError(f"{field}: part {name!r} is not a readable NPY ({exc})", field) from None
    want = "a float" if kind == "xyz" else "an integer"
    if (kind == "xyz" and dtype.kind != "f") or (kind == "faces" and dtype.kind not in "iu"):
        raise InvalidInputError(f"{field}: NPY part {name!r} has dtype {dtype}, not {want} dtype", field)
    if len(shape) != 2 or shape[1] != 3:
        raise InvalidInputError(f"{field}: NPY part {name!r} has shape {shape}, not (N, 3)", field)
    declared = int(np.prod(shape)) * dtype.itemsize
    if len(data) - handle.tell() != declared:
        raise InvalidInputError(f"{field}: NPY part {name!r} declares shape {shape} ({declared} bytes of data) "
                                f"but holds {len(data) - handle.tell()}", field)
    array = np.load(io.BytesIO(data), allow_pickle=False)
    return array.astype(np.float64 if kind == "xyz" else np.int64)
