"""The Python client of the cadret HTTP API (docs/API.md): `CadretClient`, `AsyncCadretClient`.

    from cadret.client import CadretClient

    with CadretClient("http://127.0.0.1:8000") as cadret:
        result = cadret.retrieve([{"points": points, "box": box}], top_k=5)
        best = result.results[0].matches[0]
        placed = best.place(best.mesh())      # the CAD's mesh in the scan, on the query box

Objects are dicts in the API's own shape (``{"points": ..., "box": ...}``, ``{"voxels": ...,
"scale": ...}``, ``{"mesh": {"vertices", "faces"}, "box": ...}``) in which any array may be a
numpy array and a box may be a ``geometry.OrientedBox``; arrays go out the fast way (points and
vertices as base64 float32, faces as base64 int32, grids bit-packed). Answers come back typed,
with each match's ``transform`` a (4, 4) numpy array. API errors raise `CadretError` carrying
the API's ``status``, ``code``, ``field`` and message.

A leaf module: it imports httpx and numpy (trimesh only to load a mesh), nothing of the
project, so an application needs neither torch nor the service to use it.
"""

from __future__ import annotations

import asyncio
import base64
import io
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import quote

import httpx
import numpy as np

__all__ = [
    "AsyncCadretClient",
    "CadretClient",
    "CadretConnectionError",
    "CadretError",
    "Match",
    "ObjectResult",
    "RetrieveResult",
    "encode_object",
    "encode_request",
]

DEFAULT_TIMEOUT = 30.0
DEFAULT_RETRIES = 2
DEFAULT_BACKOFF = 0.1
# statuses of a GET worth another try: a proxy's or a starting service's, never a client mistake
RETRY_STATUSES = frozenset({502, 503, 504})
# transport failures before the request left: safe to retry whatever the method
_NOT_SENT = (httpx.ConnectError, httpx.ConnectTimeout, httpx.PoolTimeout)


# ------------------------------------------------------------------ errors
class CadretError(Exception):
    """An error answered by the service: its HTTP ``status`` and the API's error body
    (``code``, ``message``, ``field`` naming the request field at fault, ``details``)."""

    def __init__(self, status: int | None, code: str, message: str, field: str | None = None,
                 details: list[dict] | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.field = field
        self.details = details or []

    def __str__(self) -> str:
        where = f" at {self.field}" if self.field else ""
        status = f"HTTP {self.status} " if self.status is not None else ""
        return f"{status}{self.code}{where}: {self.message}"

    @classmethod
    def from_response(cls, response: httpx.Response) -> CadretError:
        """Returns the error of a non-2xx answer (the API's error body, or the raw text)."""
        try:
            err = response.json()["error"]
            return cls(response.status_code, str(err["code"]), str(err["message"]), err.get("field"),
                       err.get("details"))
        except (ValueError, KeyError, TypeError):
            text = response.text.strip()[:300] or response.reason_phrase
            return cls(response.status_code, "http_error", text)


class CadretConnectionError(CadretError):
    """The service could not be reached, or the connection failed, after the retries allowed."""

    def __init__(self, url: str, exc: Exception, attempts: int) -> None:
        code = "timeout" if isinstance(exc, httpx.TimeoutException) else "connection_error"
        tries = f" (after {attempts} attempts)" if attempts > 1 else ""
        super().__init__(None, code, f"{url}: {type(exc).__name__}: {exc}{tries}")


# ------------------------------------------------------------------ encoding
def _b64(array: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(array, dtype=dtype).tobytes()).decode("ascii")


def _xyz(value: Any, name: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name}: expected an (N, 3) array, got shape {arr.shape}")
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name}: expected numbers, got dtype {arr.dtype}")
    return arr


def _is_box(value: Any) -> bool:
    return not isinstance(value, Mapping) and all(hasattr(value, a) for a in ("center", "extents", "rotation"))


def _jsonable(value: Any) -> Any:
    """Returns ``value`` with numpy arrays and scalars (and box objects) as JSON values."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if _is_box(value):
        return _box(value, "box")
    return value


def _box(box: Any, name: str) -> Any:
    """An ``OrientedBox`` (anything with center, extents, rotation (3, 3)) as the API's box."""
    if not _is_box(box):
        return _jsonable(box)
    rotation = np.asarray(box.rotation, dtype=np.float64)
    if rotation.shape != (3, 3):
        raise ValueError(f"{name}.rotation: expected a (3, 3) matrix, got shape {rotation.shape}")
    return {"center": np.asarray(box.center, dtype=np.float64).tolist(),
            "extents": np.asarray(box.extents, dtype=np.float64).tolist(),
            "rotation": {"matrix": rotation.tolist()}}


def _voxels(obj: dict, name: str) -> None:
    """Replaces an array grid (or a VoxelGrid) in ``obj["voxels"]`` by its bit-packed form."""
    grid = obj["voxels"]
    if hasattr(grid, "occupancy"):  # a geometry.VoxelGrid brings its scale along
        if obj.get("scale") is None and getattr(grid, "scale", None) is not None:
            obj["scale"] = _jsonable(np.asarray(grid.scale))
        grid = grid.occupancy
    if not isinstance(grid, np.ndarray):
        obj["voxels"] = _jsonable(grid)
        return
    if grid.ndim != 3 or len(set(grid.shape)) != 1:
        raise ValueError(f"{name}.voxels: expected an (R, R, R) grid, got shape {grid.shape}")
    if grid.dtype != bool:
        if not np.isin(grid, (0, 1)).all():
            raise ValueError(f"{name}.voxels: values must be 0/1 or booleans")
        grid = grid.astype(bool)
    obj["voxels"] = {"packed": base64.b64encode(np.packbits(grid.reshape(-1)).tobytes()).decode("ascii")}
    obj.setdefault("resolution", int(grid.shape[0]))


def _mesh(mesh: Any, name: str) -> Any:
    """A mesh (a trimesh, or {vertices, faces} with arrays) with its arrays base64-encoded."""
    if not isinstance(mesh, Mapping) and hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        mesh = {"vertices": np.asarray(mesh.vertices), "faces": np.asarray(mesh.faces)}
    if not isinstance(mesh, Mapping):
        return _jsonable(mesh)
    out = {k: _jsonable(v) for k, v in mesh.items() if k not in ("vertices", "faces")}
    vertices, faces = mesh.get("vertices"), mesh.get("faces")
    if isinstance(vertices, np.ndarray):
        out["vertices"] = {"base64": _b64(_xyz(vertices, f"{name}.mesh.vertices"), "<f4")}
    elif vertices is not None:
        out["vertices"] = _jsonable(vertices)
    if isinstance(faces, np.ndarray):
        faces = _xyz(faces, f"{name}.mesh.faces")
        if faces.dtype.kind not in "iu" or (faces.size and (faces.min() < 0 or faces.max() >= 2**31)):
            raise ValueError(f"{name}.mesh.faces: expected vertex indices in [0, 2^31)")
        out["faces"] = {"base64": _b64(faces, "<i4")}
    elif faces is not None:
        out["faces"] = _jsonable(faces)
    return out


def encode_object(obj: Mapping, name: str = "objects[0]") -> dict:
    """Returns the API's JSON form of one query object (``name`` prefixes the errors).

    Points (N, 3) and mesh vertices go out as base64 little-endian float32, faces as base64
    int32, an (R, R, R) grid bit-packed (``resolution`` set from it); boxes may be
    ``OrientedBox``-like; lists and dicts already in the API's shape pass through.

    Raises:
        ValueError: an array of the wrong shape or type, naming the field.
    """
    if not isinstance(obj, Mapping):
        raise ValueError(f"{name}: expected a dict such as {{'points': ..., 'box': ...}}, got {type(obj).__name__}")
    out = dict(obj)
    if isinstance(out.get("points"), np.ndarray):
        out["points"] = {"base64": _b64(_xyz(out["points"], f"{name}.points"), "<f4")}
    if "voxels" in out:
        _voxels(out, name)
    if "mesh" in out:
        out["mesh"] = _mesh(out["mesh"], name)
    if out.get("box") is not None:
        out["box"] = _box(out["box"], f"{name}.box")
    return _jsonable(out)


def encode_request(objects: Sequence[Mapping], top_k: int = 5, **options: Any) -> dict:
    """Returns the ``POST /retrieve`` body of ``objects``; ``options`` are the request's other
    fields (``categories``, ``exclude``, ``heading_search``, ``box_search``, ``rerank``, ``real_size``,
    ``min_score``)."""
    if isinstance(objects, Mapping) or not isinstance(objects, Sequence):
        raise ValueError("objects: expected a list of objects")
    body = {"objects": [encode_object(o, f"objects[{i}]") for i, o in enumerate(objects)], "top_k": top_k}
    body.update({k: _jsonable(v) for k, v in options.items()})
    return body


# ------------------------------------------------------------------ results
@dataclass(frozen=True, eq=False)  # compared by identity: an array field has no truth value
class Match:
    """One CAD matched to a query object; ``transform`` (4, 4) takes the CAD's normalised mesh
    (what `mesh()` downloads) onto the query box, turned by ``heading_turns`` quarter turns."""

    cad_id: str
    synset: str
    category: str
    score: float
    similarity: float
    geometry: float | None
    heading_turns: int
    rank: int
    transform: np.ndarray
    _client: Any = field(default=None, repr=False, compare=False)

    @property
    def model_id(self) -> str:
        return self.cad_id.split("/", 1)[-1]

    def place(self, mesh: Any) -> Any:
        """Returns a copy of ``mesh`` (a trimesh, or (N, 3) points) moved by ``transform``."""
        if isinstance(mesh, np.ndarray):
            pts = _xyz(mesh, "mesh")
            return pts @ self.transform[:3, :3].T + self.transform[:3, 3]
        placed = mesh.copy()
        placed.apply_transform(self.transform)
        return placed

    def mesh(self, format: str | None = None):
        """Downloads this CAD's mesh (a trimesh); a coroutine from an `AsyncCadretClient`."""
        if self._client is None:
            raise RuntimeError("this match was not answered through a client: no service to download from")
        return self._client.mesh(self.cad_id, format=format)

    @classmethod
    def from_json(cls, data: Mapping, client: Any = None) -> Match:
        return cls(cad_id=data["cad_id"], synset=data["synset"], category=data["category"],
                   score=float(data["score"]), similarity=float(data["similarity"]),
                   geometry=None if data.get("geometry") is None else float(data["geometry"]),
                   heading_turns=int(data.get("heading_turns", 0)), rank=int(data["rank"]),
                   transform=np.asarray(data["transform"], dtype=np.float64).reshape(4, 4),
                   _client=client)


@dataclass(frozen=True)
class ObjectResult:
    """The matches of one query object, best first, with the calibrated ``confidence``."""

    matches: list[Match]
    confidence: float
    warnings: list[str]

    @property
    def best(self) -> Match | None:
        return self.matches[0] if self.matches else None


@dataclass(frozen=True)
class RetrieveResult:
    """A ``POST /retrieve`` answer: one `ObjectResult` per object, in order; ``raw`` the JSON."""

    index_version: str
    results: list[ObjectResult]
    raw: dict = field(repr=False, compare=False)

    @classmethod
    def from_json(cls, answer: Mapping, client: Any = None) -> RetrieveResult:
        results = [
            ObjectResult(matches=[Match.from_json(m, client) for m in r["matches"]],
                         confidence=float(r["confidence"]), warnings=list(r.get("warnings", [])))
            for r in answer["results"]
        ]
        return cls(index_version=answer["index_version"], results=results, raw=dict(answer))


# ------------------------------------------------------------------ clients
def _cad_path(cad_id: str) -> str:
    synset, sep, model_id = cad_id.partition("/")
    if not sep or not synset or not model_id:
        raise ValueError(f"cad_id: expected '<synset>/<model_id>', got {cad_id!r}")
    return f"/cads/{quote(synset, safe='')}/{quote(model_id, safe='')}"


def _format(format: str | None) -> dict:
    return {} if format is None else {"format": format}


def _load_mesh(response: httpx.Response):
    import trimesh  # heavy; only the mesh download needs it

    kind = response.headers.get("content-type", "").split(";")[0].strip()
    file_type = {"model/gltf-binary": "glb", "model/obj": "obj", "model/ply": "ply"}.get(kind, "obj")
    # the file as served, vertices in file order: the transform was computed on exactly these;
    # an OBJ's MTL and textures are not in the response, so not looked for
    return trimesh.load(io.BytesIO(response.content), file_type=file_type, force="mesh", process=False,
                        maintain_order=True, skip_materials=file_type == "obj")


class _Base:
    """What both clients share: settings, request bodies, retry decisions, answer parsing."""

    def __init__(self, url: str, timeout: float | httpx.Timeout | None, token: str | None,
                 retries: int, backoff: float) -> None:
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.url = url.rstrip("/")
        self.retries = int(retries)
        self.backoff = float(backoff)
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._options = {"base_url": self.url, "timeout": timeout, "headers": headers}

    def _retry_delay(self, method: str, attempt: int, exc: Exception | None = None,
                     status: int | None = None) -> float | None:
        """Seconds to wait before another try, or None when this outcome is final: any call
        is retried when its request never left; a GET also when the connection failed or a
        gateway/unready status came back. A 4xx never is."""
        if attempt >= self.retries:
            return None
        if exc is not None:
            retry = isinstance(exc, _NOT_SENT) or (method == "GET" and isinstance(exc, httpx.TransportError))
        else:
            retry = method == "GET" and status in RETRY_STATUSES
        return self.backoff * 2**attempt if retry else None

    def _fail(self, path: str, exc: Exception, attempt: int) -> CadretConnectionError:
        return CadretConnectionError(self.url + path, exc, attempt + 1)

    @staticmethod
    def _checked(response: httpx.Response) -> httpx.Response:
        if not response.is_success:
            raise CadretError.from_response(response)
        return response

    @staticmethod
    def _scene_body(objects, include_points: bool, top_k: int, options: dict) -> dict:
        body = encode_request(objects, top_k=top_k, **options)
        body["include_points"] = bool(include_points)
        return body


class CadretClient(_Base):
    """A synchronous client of one cadret service (it reuses its connections).

    Args:
        url: the service, e.g. ``http://127.0.0.1:8000``.
        timeout: seconds (or an ``httpx.Timeout``) for each attempt.
        token: the admin bearer token, sent with every request (``GET /index`` shows paths).
        retries: further attempts of a request that failed without an answer (GETs; any call
            whose connection could not be opened) or of a GET answered 502/503/504.
        backoff: seconds before the first retry, doubling each time.
    """

    def __init__(self, url: str = "http://127.0.0.1:8000", timeout: float | httpx.Timeout | None = DEFAULT_TIMEOUT,
                 token: str | None = None, retries: int = DEFAULT_RETRIES, backoff: float = DEFAULT_BACKOFF) -> None:
        super().__init__(url, timeout, token, retries, backoff)
        self._http = httpx.Client(**self._options)

    def __enter__(self) -> CadretClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _request(self, method: str, path: str, **kwargs) -> httpx.Response:
        attempt = 0
        while True:
            try:
                response = self._http.request(method, path, **kwargs)
            except httpx.TransportError as exc:
                delay = self._retry_delay(method, attempt, exc=exc)
                if delay is None:
                    raise self._fail(path, exc, attempt) from exc
            else:
                delay = self._retry_delay(method, attempt, status=response.status_code)
                if delay is None:
                    return self._checked(response)
            time.sleep(delay)
            attempt += 1

    def retrieve(self, objects: Sequence[Mapping], top_k: int = 5, **options: Any) -> RetrieveResult:
        """``POST /retrieve``: the ``top_k`` best CADs of each object (see the module doc)."""
        body = encode_request(objects, top_k=top_k, **options)
        return RetrieveResult.from_json(self._request("POST", "/retrieve", json=body).json(), self)

    def retrieve_scene(self, objects: Sequence[Mapping], include_points: bool = False, top_k: int = 5,
                       **options: Any) -> bytes:
        """``POST /retrieve/scene``: a GLB (bytes) of each object's top CAD placed in the scan."""
        body = self._scene_body(objects, include_points, top_k, options)
        return self._request("POST", "/retrieve/scene", json=body).content

    def index(self) -> dict:
        """``GET /index``: the live index's version, counts, checkpoint and catalog."""
        return self._request("GET", "/index").json()

    def cad(self, cad_id: str) -> dict:
        """``GET /cads/{synset}/{model_id}``: one CAD's metadata."""
        return self._request("GET", _cad_path(cad_id)).json()

    def mesh(self, cad_id: str, format: str | None = None):
        """``GET /cads/{synset}/{model_id}/mesh``: the CAD's normalised mesh, as a trimesh;
        ``format`` (``"obj"``, ``"glb"``) asks for that file format where the service has it."""
        return _load_mesh(self._request("GET", _cad_path(cad_id) + "/mesh", params=_format(format)))

    def wait_ready(self, timeout: float = 120.0, interval: float = 0.2) -> dict:
        """Polls ``GET /health/ready`` until the service has an index live; returns its answer.

        Raises:
            CadretError: still not ready after ``timeout`` seconds (the last answer's error).
        """
        deadline = time.monotonic() + timeout
        while True:
            try:
                response = self._http.get("/health/ready")
                if response.status_code == 200:
                    return response.json()
                last: CadretError = CadretError.from_response(response)
            except httpx.TransportError as exc:
                last = self._fail("/health/ready", exc, 0)
            if time.monotonic() >= deadline:
                raise last
            time.sleep(interval)


class AsyncCadretClient(_Base):
    """The asyncio twin of `CadretClient` (same arguments; methods are coroutines, and so is
    ``Match.mesh()`` of the matches it returns)."""

    def __init__(self, url: str = "http://127.0.0.1:8000", timeout: float | httpx.Timeout | None = DEFAULT_TIMEOUT,
                 token: str | None = None, retries: int = DEFAULT_RETRIES, backoff: float = DEFAULT_BACKOFF) -> None:
        super().__init__(url, timeout, token, retries, backoff)
        self._http = httpx.AsyncClient(**self._options)

    async def __aenter__(self) -> AsyncCadretClient:
        return self

    async def __aexit__(self, *exc) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _request(self, method: str, path: str, **kwargs) -> httpx.Response:
        attempt = 0
        while True:
            try:
                response = await self._http.request(method, path, **kwargs)
            except httpx.TransportError as exc:
                delay = self._retry_delay(method, attempt, exc=exc)
                if delay is None:
                    raise self._fail(path, exc, attempt) from exc
            else:
                delay = self._retry_delay(method, attempt, status=response.status_code)
                if delay is None:
                    return self._checked(response)
            await asyncio.sleep(delay)
            attempt += 1

    async def retrieve(self, objects: Sequence[Mapping], top_k: int = 5, **options: Any) -> RetrieveResult:
        body = encode_request(objects, top_k=top_k, **options)
        response = await self._request("POST", "/retrieve", json=body)
        return RetrieveResult.from_json(response.json(), self)

    async def retrieve_scene(self, objects: Sequence[Mapping], include_points: bool = False, top_k: int = 5,
                             **options: Any) -> bytes:
        body = self._scene_body(objects, include_points, top_k, options)
        return (await self._request("POST", "/retrieve/scene", json=body)).content

    async def index(self) -> dict:
        return (await self._request("GET", "/index")).json()

    async def cad(self, cad_id: str) -> dict:
        return (await self._request("GET", _cad_path(cad_id))).json()

    async def mesh(self, cad_id: str, format: str | None = None):
        return _load_mesh(await self._request("GET", _cad_path(cad_id) + "/mesh", params=_format(format)))

    async def wait_ready(self, timeout: float = 120.0, interval: float = 0.2) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            try:
                response = await self._http.get("/health/ready")
                if response.status_code == 200:
                    return response.json()
                last: CadretError = CadretError.from_response(response)
            except httpx.TransportError as exc:
                last = self._fail("/health/ready", exc, 0)
            if time.monotonic() >= deadline:
                raise last
            await asyncio.sleep(interval)
