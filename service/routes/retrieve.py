"""POST /retrieve: the HTTP entry of the retrieval pipeline (``service.query.retrieve``).

``answer`` parses a raw body, runs the pipeline on the app's live index and micro-batcher and
writes the JSON answer; the FastAPI route serves it (a direct ASGI entry in front of FastAPI
was measured and taken out: docs/benchmarks/service.md).
"""

from __future__ import annotations

import gc
import logging

from fastapi import APIRouter, Request, Response
from pydantic_core import to_json

from service import query
from service.routes.deps import current_serving, parse_body
from service.schemas import ErrorResponse, RetrieveRequest, RetrieveResponse
from service.settings import Settings

log = logging.getLogger("cadret.service")
router = APIRouter(tags=["retrieve"])
PATH = "/retrieve"


# bodies from this size on are parsed with the cyclic garbage collector paused (parse_request)
PAUSE_GC_FROM_BYTES = 1 << 20


def parse_request(raw: bytes) -> RetrieveRequest:
    """Returns the validated request of a raw body (read as JSON, whatever its content-type).

    A body of PAUSE_GC_FROM_BYTES or more (points sent as a JSON list: 100k points are ~3 MB)
    is parsed with the cyclic collector paused. Its parse allocates a few Python objects per
    point, none of them in a cycle, and the collector would otherwise run hundreds of times
    during it (docs/benchmarks/service.md). The pause is process-wide, for the parse only.

    The parse is ``parse_body``'s (service/routes/deps.py).

    Raises:
        MalformedJsonError: not JSON. InvalidRequestError: not a request (names the field).
    """
    if len(raw) < PAUSE_GC_FROM_BYTES or not gc.isenabled():
        return _parse(raw)
    gc.disable()
    try:
        return _parse(raw)
    finally:
        gc.enable()


def _parse(raw: bytes) -> RetrieveRequest:
    return parse_body(raw, RetrieveRequest)


async def answer(app, raw: bytes) -> bytes:
    """Returns the JSON answer to the raw body of a /retrieve request on ``app``.

    The answer is written by pydantic-core from the plain dicts ``retrieve`` returns (of the
    RetrieveResponse shape, which tests/service/test_retrieve.py validates).

    Raises:
        ServiceError: every client mistake (4xx, naming the field) and 503 before an index.
    """
    # a large body (points as a JSON list) takes most of a second to parse: in the worker
    # process of service/body_parser.py, which a thread's GIL would not leave the loop free
    request = parse_request(raw) if len(raw) < PAUSE_GC_FROM_BYTES else await app.state.body_parser(raw)
    settings: Settings = app.state.settings
    serving = current_serving(app)
    response = await query.retrieve(request, serving, app.state.batcher.embed,
                                    query.Limits.from_settings(settings), serving.calibration)
    app.state.metrics.objects.inc(len(request.objects))
    return to_json(response)


@router.post(
    PATH,
    response_model=RetrieveResponse,
    summary="retrieve the most similar CADs for each object",
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": {"$ref": "#/components/schemas/RetrieveRequest"}}},
        }
    },
    responses={
        413: {"model": ErrorResponse, "description": "body larger than CADRET_MAX_BODY_BYTES"},
        422: {"model": ErrorResponse, "description": "malformed or out-of-limit input (names the field)"},
        503: {"model": ErrorResponse, "description": "no index loaded yet"},
    },
)
async def retrieve(request: Request) -> Response:
    """Embeds every object (a voxel grid with its scale, or points with an oriented box) and
    returns its most similar CADs; the body is a RetrieveRequest (read as JSON whatever its
    content-type, so the route reads it itself)."""
    return Response(await answer(request.app, await request.body()), media_type="application/json")


def request_schemas() -> dict[str, dict]:
    """Returns the JSON schemas of RetrieveRequest and the models it uses, by name, for the
    OpenAPI document's components (the route reads its body itself, so FastAPI does not add
    them)."""
    schema = RetrieveRequest.model_json_schema(ref_template="#/components/schemas/{model}")
    defs = schema.pop("$defs", {})
    return {**defs, "RetrieveRequest": schema}
