"""POST /retrieve: the HTTP entry of the retrieval pipeline (``service.query.retrieve``).

``read_request`` reads and validates a body, ``run`` runs the pipeline on the app's live index
and micro-batcher, and the route writes the JSON answer; the FastAPI route serves it (a direct ASGI entry in front of FastAPI
was measured and taken out: docs/benchmarks/service.md). The body is JSON or a multipart body
with file parts (service/bodies.py).
"""

from __future__ import annotations

import gc
import logging

from fastapi import APIRouter, Request, Response
from pydantic_core import to_json

from service import bodies, query
from service.errors import InvalidInputError, error_responses
from service.routes.deps import current_serving, parse_json
from service.schemas import RetrieveRequest, RetrieveResponse, SceneRequest
from service.settings import Settings

log = logging.getLogger("cadret.service")
router = APIRouter(tags=["retrieve"])
PATH = "/retrieve"


# bodies from this size on are parsed with the cyclic garbage collector paused (parse_request)
PAUSE_GC_FROM_BYTES = 1 << 20


def parse_request(raw: bytes, field: str = "body", model: type[RetrieveRequest] = RetrieveRequest) -> RetrieveRequest:
    """Returns the validated ``model`` (RetrieveRequest or a body that extends it, SceneRequest)
    of a raw JSON body (``field``: what JSON errors name).

    A body of PAUSE_GC_FROM_BYTES or more (points sent as a JSON list: 100k points are ~3 MB)
    is parsed with the cyclic collector paused. Its parse allocates a few Python objects per
    point; the collections those allocations trigger would otherwise walk every live object of
    the process many times over (measured: docs/benchmarks/service.md).

    The parse is ``parse_json``'s (service/routes/deps.py, shared with the rebuild route).

    Raises:
        MalformedJsonError: not JSON. InvalidRequestError: not a request (names the field).
    """
    if len(raw) < PAUSE_GC_FROM_BYTES or not gc.isenabled():
        return _parse(raw, field, model)
    gc.disable()
    try:
        return _parse(raw, field, model)
    finally:
        gc.enable()


def _parse(raw: bytes, field: str, model: type[RetrieveRequest]) -> RetrieveRequest:
    return parse_json(raw, model, field)


def parse_body(raw: bytes, files: dict[str, bytes] | None,
               model: type[RetrieveRequest] = RetrieveRequest) -> RetrieveRequest:
    """Returns the validated request of a JSON body (``files`` None) or of a multipart body's
    ``request`` part and file parts, the file parts decoded into the request."""
    request = parse_request(raw, "body" if files is None else bodies.REQUEST_PART, model)
    if files is not None:
        bodies.resolve_files(request, files)
    elif (field := next(bodies.file_fields(request), None)) is not None:
        raise InvalidInputError(f"{field}: file parts are read from a multipart/form-data body only", field)
    return request


async def read_request(request: Request, model: type[RetrieveRequest] = RetrieveRequest) -> RetrieveRequest:
    """Reads and validates the body of an HTTP request: JSON, or multipart with file parts."""
    if bodies.body_form(request.headers.get("content-type")) == bodies.MULTIPART:
        raw, files = await bodies.read_multipart(request, request.app.state.settings.max_body_bytes)
    else:
        raw, files = await request.body(), None
    # a large body (points as a JSON list) takes most of a second to parse: in the worker
    # process of service/body_parser.py, as a thread's GIL would not leave the loop free (F7)
    size = len(raw) + sum(len(f) for f in (files or {}).values())
    if size < PAUSE_GC_FROM_BYTES:
        return parse_body(raw, files, model)
    return await request.app.state.body_parser(raw, files, model)


async def run(app, request: RetrieveRequest, serving=None) -> dict:
    """Returns the RetrieveResponse (plain dicts) of a validated request on ``app``'s live index
    (or ``serving``, a snapshot the caller already holds) and micro-batcher.

    Raises:
        ServiceError: every client mistake (4xx, naming the field) and 503 before an index.
    """
    settings: Settings = app.state.settings
    serving = serving or current_serving(app)
    response = await query.retrieve(request, serving, app.state.batcher.embed,
                                    query.Limits.from_settings(settings), serving.calibration)
    app.state.metrics.objects.inc(len(request.objects))
    return response


def request_body_doc(model: type[RetrieveRequest]) -> dict:
    """Returns the OpenAPI ``requestBody`` of a route reading a ``model`` body as JSON or multipart."""
    ref = {"$ref": f"#/components/schemas/{model.__name__}"}
    return {
        "required": True,
        "content": {
            bodies.JSON: {"schema": ref},
            bodies.MULTIPART: {"schema": {
                "type": "object",
                "required": [bodies.REQUEST_PART],
                "properties": {bodies.REQUEST_PART: ref},
                "additionalProperties": {"type": "string", "format": "binary",
                                         "description": "a file part named by a {'file': name} of the "
                                         "request: PLY, NPY or raw little-endian float32"},
            }, "example": {bodies.REQUEST_PART: {"objects": [{"points": {"file": "scan"}, "box": {
                "center": [0.2, 0.2, 0.4], "extents": [0.5, 0.85, 0.45], "rotation": {"yaw": 0.3, "up": "z"}}}],
                "top_k": 5}, "scan": "(binary: a PLY, an NPY of shape (N, 3) or raw float32 xyz)"}},
        },
    }


# what a route reading a request body can answer besides 200
BODY_ERRORS = error_responses(400, 413, 415, 422, 503, descriptions={
    400: "a gzip or multipart body that cannot be decoded",
    422: "malformed or out-of-limit input (the error names the field)"})


@router.post(
    PATH,
    response_model=RetrieveResponse,
    summary="retrieve the most similar CADs for each object",
    openapi_extra={"requestBody": request_body_doc(RetrieveRequest)},
    responses=BODY_ERRORS,
)
async def retrieve(request: Request) -> Response:
    """Embeds every object (a voxel grid with its scale, or points with an oriented box) and
    returns its most similar CADs; the body is a RetrieveRequest as JSON, or a multipart body
    of a `request` part and the file parts it names (the route reads it itself).

    The answer is written by pydantic-core from the plain dicts ``run`` returns (of the
    RetrieveResponse shape, which tests/service/test_retrieve.py validates)."""
    response = await run(request.app, await read_request(request))
    return Response(to_json(response), media_type="application/json")


def request_schemas() -> dict[str, dict]:
    """Returns the JSON schemas of RetrieveRequest, SceneRequest and the models they use, by
    name, for the OpenAPI document's components (the routes read their bodies themselves, so
    FastAPI does not add them)."""
    out: dict[str, dict] = {}
    for model in (RetrieveRequest, SceneRequest):
        schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
        out.update(schema.pop("$defs", {}))
        out[model.__name__] = schema
    return out
