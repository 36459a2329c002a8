"""The service's domain exceptions with their HTTP statuses, and the JSON error body.

Errors are JSON ``{"error": {"status", "code", "message", "field"}}`` where ``field`` names
the request field at fault in the form ``objects[0].box.extents``. Client mistakes are 4xx;
a 5xx only ever means a fault of the service.
"""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from geometry import MeshLoadError
from index.store import IndexCorruptError, IndexMismatchError

log = logging.getLogger("cadret.service")

# union tags that pydantic puts into error locations (see service/schemas.py)
_OBJECT_TAGS = ("voxels", "points", "mesh")
_UNION_TAGS = {
    "voxels": ("dense", "indices", "packed"),
    "rotation": ("quaternion", "matrix", "yaw"),
    "points": ("list", "base64"),
    "vertices": ("list", "base64"),
    "faces": ("list", "base64"),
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

    def __init__(self, position: int | None, reason: str) -> None:
        at = f" at character {position}" if position is not None else ""
        message = f"body: not valid JSON{at} ({reason})"
        super().__init__(message, "body", [{"field": "body", "message": message}])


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
        code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        response = error_json(exc.status_code, code, str(exc.detail))
        response.headers.update(exc.headers or {})  # a 405's Allow
        return response

    @app.exception_handler(MeshLoadError)
    async def _mesh_error(request: Request, exc: MeshLoadError) -> JSONResponse:
        return error_json(404, "mesh_unreadable", str(exc))

    @app.exception_handler(Exception)
    async def _internal_error(request: Request, exc: Exception) -> JSONResponse:
        log.error("%s %s failed", request.method, request.url.path, exc_info=exc)
        return internal_error_response()

    @app.exception_handler(IndexCorruptError)
    @app.exception_handler(IndexMismatchError)
    async def _index_error(request: Request, exc: Exception) -> JSONResponse:
        log.error("index error: %s", exc)
        return error_json(503, "index_unavailable", str(exc))
