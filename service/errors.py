"""The service's domain exceptions with their HTTP statuses, and the JSON error body.

Errors are JSON ``{"error": {"status", "code", "message", "field", "details"}}`` where ``field``
names the request field at fault in the form ``objects[0].box.extents`` (``details``: every
problem, when a body has several). Client mistakes are 4xx; a 5xx only ever means a fault of
the service (or 503: no index yet). ``error_responses`` declares them in the OpenAPI document.
"""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import iter_route_contexts
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from geometry import MeshLoadError
from index.store import IndexCorruptError, IndexMismatchError
from readers.snapshot import SnapshotError
from service.request_id import current_request_id
from service.schemas import ErrorResponse

log = logging.getLogger("cadret.service")

# union tags that pydantic puts into error locations (see service/schemas.py)
_OBJECT_TAGS = ("voxels", "points", "mesh")
_UNION_TAGS = {
    "voxels": ("dense", "indices", "packed"),
    "rotation": ("quaternion", "matrix", "yaw"),
    "points": ("list", "base64", "file"),
    "vertices": ("list", "base64", "file"),
    "faces": ("list", "base64", "file"),
    "box": ("extents", "trs", "size"),
}


class ServiceError(Exception):
    """Base of the service's domain errors: a status, a code, a message and maybe a field."""

    status = 500
    code = "internal_error"

    def __init__(self, message: str, field: str | None = None, details: list[dict] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field
        self.details = details  # per-field problems, when there are several


class InvalidRequestError(ServiceError):
    """The body does not fit the request schema: pydantic's errors, each naming its field."""

    status = 422
    code = "invalid_request"

    def __init__(self, errors: list[dict]) -> None:
        first = errors[0] if errors else {"loc": (), "msg": "invalid request"}
        field = format_loc(first.get("loc", ()))
        details = [
            {"field": format_loc(e.get("loc", ())), "message": str(e.get("msg", ""))} for e in errors[:20]
        ]
        super().__init__(f"{field}: {first.get('msg')}", field, details)


class MalformedJsonError(ServiceError):
    """The body is not JSON (position: the character where parsing failed, when known)."""

    status = 422
    code = "malformed_json"

    def __init__(self, position: int | None, reason: str, field: str = "body") -> None:
        at = f" at character {position}" if position is not None else ""
        message = f"{field}: not valid JSON{at} ({reason})"
        super().__init__(message, field, [{"field": field, "message": message}])


class MalformedBodyError(ServiceError):
    """The body cannot be decoded as its headers say (a broken gzip stream or multipart body)."""

    status = 400
    code = "malformed_body"


class UnsupportedMediaTypeError(ServiceError):
    """A Content-Type or Content-Encoding the route does not read; ``accepted`` lists what it does."""

    status = 415
    code = "unsupported_media_type"

    def __init__(self, message: str, field: str, accepted: tuple[str, ...]) -> None:
        super().__init__(message, field, [{"field": field, "message": message, "accepted": list(accepted)}])
        self.accepted = accepted


class InvalidInputError(ServiceError):
    """A request field is well-formed JSON but not acceptable (NaN, wrong grid size, ...)."""

    status = 422
    code = "invalid_input"


class LimitExceededError(ServiceError):
    """A configured limit (objects, points, top_k) is exceeded."""

    status = 422
    code = "limit_exceeded"


class RequestTimeoutError(ServiceError):
    """The request body did not arrive within its deadline (service/deadlines.py)."""

    status = 408
    code = "body_timeout"


class ShuttingDownError(ServiceError):
    """The server process stopped (SIGTERM) before it could answer: retry elsewhere."""

    status = 503
    code = "shutting_down"


class NotFoundError(ServiceError):
    status = 404
    code = "not_found"


class NotReadyError(ServiceError):
    status = 503
    code = "not_ready"


class AdminDisabledError(ServiceError):
    """No admin token is configured, so admin endpoints are off."""

    status = 403
    code = "admin_disabled"


class UnauthorizedError(ServiceError):
    status = 401
    code = "unauthorized"


class ForbiddenPathError(ServiceError):
    """A rebuild asked for a folder outside the allowed roots."""

    status = 403
    code = "path_not_allowed"


class JobRunningError(ServiceError):
    status = 409
    code = "rebuild_running"


class VersionUnusableError(ServiceError):
    """A stored index version that cannot go live here (damaged, or its checkpoint is gone)."""

    status = 409
    code = "version_unusable"


class VersionConflictError(ServiceError):
    """An uploaded snapshot names a version the store holds with other files."""

    status = 409
    code = "version_conflict"


def format_loc(loc: tuple | list) -> str:
    """Returns a pydantic location as ``objects[0].box.extents`` (union tags dropped)."""
    parts: list[str] = []
    items = [x for x in loc if x != "body"]
    for i, item in enumerate(items):
        prev = items[i - 1] if i else None
        tags = _OBJECT_TAGS if isinstance(prev, int) else _UNION_TAGS.get(prev, ())
        if isinstance(item, str) and item in tags:
            continue  # the discriminator tag pydantic inserts, not a field of the request
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(("." if parts else "") + str(item))
    return "".join(parts) or "body"


# what each error status means, for the OpenAPI document (a route may say more)
ERROR_DESCRIPTIONS = {
    401: "missing or wrong bearer token",
    403: "admin endpoints disabled (CADRET_ADMIN_TOKEN not set)",
    404: "no such resource",
    408: "request body not received within CADRET_BODY_TIMEOUT_S (service/deadlines.py, any route reading a body)",
    409: "a rebuild job is already running",
    413: "request body larger than CADRET_MAX_BODY_BYTES",
    415: "a body of a media type the route does not read (the error lists the accepted ones)",
    422: "the body is not JSON, or not a valid request (the error names the field)",
    500: "a fault of the service (logged; no internals in the body)",
    503: "no index loaded yet (starting, building, or startup failed), or the process is stopping",
}


def error_responses(*statuses: int, descriptions: dict[int, str] | None = None) -> dict[int, dict]:
    """Returns a route's ``responses=``: the error body for each status it can answer, and 500.

    tests/service/test_openapi.py drives every route with bad requests and checks that the
    statuses answered are exactly the ones declared here."""
    notes = {**ERROR_DESCRIPTIONS, **(descriptions or {})}
    out: dict[int, dict] = {}
    for status in sorted({*statuses, 500}):
        out[status] = {"model": ErrorResponse, "description": notes[status]}
        if status == 401:
            out[status]["headers"] = {"WWW-Authenticate": {"description": "Bearer", "schema": {"type": "string"}}}
    return out


def drop_fastapi_validation_error(doc: dict) -> dict:
    """Removes the 422 ``HTTPValidationError`` FastAPI adds to every route with parameters.

    The service never answers that shape (register_error_handlers turns validation errors into
    the error body), and a route that can answer 422 declares it with ``error_responses``."""
    for operations in doc.get("paths", {}).values():
        for operation in operations.values():
            response = operation.get("responses", {}).get("422", {})
            if "HTTPValidationError" in str(response.get("content", "")):
                del operation["responses"]["422"]
    schemas = doc.get("components", {}).get("schemas", {})
    for name in ("HTTPValidationError", "ValidationError"):
        schemas.pop(name, None)
    return doc


def error_json(status: int, code: str, message: str, field: str | None = None, **extra) -> JSONResponse:
    """Returns the JSON error response."""
    body = {"status": status, "code": code, "message": message, "field": field}
    body.update(extra)
    headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
    return JSONResponse({"error": body}, status_code=status, headers=headers)


def service_error_response(exc: ServiceError) -> JSONResponse:
    """Returns the JSON error response of a domain error."""
    extra = {"details": exc.details} if exc.details is not None else {}
    return error_json(exc.status, exc.code, exc.message, exc.field, **extra)


def internal_error_response() -> JSONResponse:
    """Returns the 500 answered for a fault of the service (the traceback goes to the log)."""
    return error_json(500, "internal_error", "internal error of the service (logged)")


def register_error_handlers(app: FastAPI) -> None:
    """Installs the exception handlers of the app."""

    @app.exception_handler(ServiceError)
    async def _service_error(request: Request, exc: ServiceError) -> JSONResponse:
        return service_error_response(exc)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = exc.errors()
        if errors and errors[0].get("type") == "json_invalid":
            # pydantic puts the character offset where a field would be: ("body", 13)
            where = [x for x in errors[0].get("loc", ()) if isinstance(x, int)]
            return service_error_response(MalformedJsonError(where[-1] if where else None, errors[0].get("msg")))
        return service_error_response(InvalidRequestError(errors))

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 405:
            return method_not_allowed(request)
        code = {404: "not_found"}.get(exc.status_code, "http_error")
        response = error_json(exc.status_code, code, str(exc.detail))
        response.headers.update(exc.headers or {})
        return response

    @app.exception_handler(SnapshotError)
    async def _snapshot_error(request: Request, exc: SnapshotError) -> JSONResponse:
        detail = [{"field": "body", "member": exc.member, "message": str(exc)}]
        return error_json(422, f"snapshot_{exc.problem}", f"body: {exc}", "body", details=detail)

    @app.exception_handler(MeshLoadError)
    async def _mesh_error(request: Request, exc: MeshLoadError) -> JSONResponse:
        return error_json(404, "mesh_unreadable", str(exc))

    @app.exception_handler(Exception)
    async def _internal_error(request: Request, exc: Exception) -> JSONResponse:
        log.error("%s %s failed (request %s)", request.method, request.url.path, current_request_id(),
                  exc_info=exc)
        return internal_error_response()

    @app.exception_handler(IndexCorruptError)
    @app.exception_handler(IndexMismatchError)
    async def _index_error(request: Request, exc: Exception) -> JSONResponse:
        log.error("index error (request %s): %s", current_request_id(), exc)
        return error_json(503, "index_unavailable", str(exc))


def method_not_allowed(request: Request) -> JSONResponse:
    """Returns the 405 for ``request`` with ``Allow`` listing the methods of every route of its
    path (Starlette names only the first route that matched the path)."""
    allowed: set[str] = set()
    for route in iter_route_contexts(request.app.router.routes):  # included routers flattened
        if route.matches(request.scope)[0] != Match.NONE:
            allowed |= set(route.methods or ())
    allow = ", ".join(sorted(allowed))
    response = error_json(405, "method_not_allowed",
                          f"method {request.method} is not allowed on {request.url.path} (allowed: {allow})",
                          "method")
    response.headers["Allow"] = allow
    return response
