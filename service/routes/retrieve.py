"""POST /retrieve: the HTTP entry of the retrieval pipeline (``service.query.retrieve``).

``answer`` parses a raw body, runs the pipeline on the app's live index and micro-batcher and
writes the JSON answer; the FastAPI route serves it (a direct ASGI entry in front of FastAPI
was measured and taken out: docs/benchmarks/service.md).
"""

from __future__ import annotations

import asyncio
import gc
import json
import logging

from fastapi import APIRouter, Request, Response
from pydantic import ValidationError
from pydantic_core import to_json

from service import query
from service.errors import (
    InvalidRequestError,
    MalformedJsonError,
)
from service.routes.deps import current_serving
from service.schemas import ErrorResponse, RetrieveRequest, RetrieveResponse, SceneRequest
from service.settings import Settings

log = logging.getLogger("cadret.service")
router = APIRouter(tags=["retrieve"])
PATH = "/retrieve"


# bodies from this size on are parsed with the cyclic garbage collector paused (parse_request)
PAUSE_GC_FROM_BYTES = 1 << 20


def parse_request(raw: bytes, model: type[RetrieveRequest] = RetrieveRequest) -> RetrieveRequest:
    """Returns the validated request of a raw body (read as JSON, whatever its content-type):
    a ``model``, RetrieveRequest or a body that extends it (``SceneRequest``).

    A body of PAUSE_GC_FROM_BYTES or more (points sent as a JSON list: 100k points are ~3 MB)
    is parsed with the cyclic collector paused. Its parse allocates a few Python objects per
    point, none of them in a cycle, and the collector would otherwise run hundreds of times
    during it (docs/benchmarks/service.md). The pause is process-wide, for the parse only.

    pydantic-core parses and validates in one pass. JSON it rejects goes through Python's json
    module once more: what that parses (NaN literals, say) is validated as FastAPI would, and
    what it cannot parse is a MalformedJsonError naming the character.

    Raises:
        MalformedJsonError: not JSON. InvalidRequestError: not a request (names the field).
    """
    if len(raw) < PAUSE_GC_FROM_BYTES or not gc.isenabled():
        return _parse(raw, model)
    gc.disable()
    try:
        return _parse(raw, model)
    finally:
        gc.enable()


def _parse(raw: bytes, model: type[RetrieveRequest]) -> RetrieveRequest:
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        if not any(e.get("type") == "json_invalid" for e in errors):
            raise InvalidRequestError(errors) from None
    try:
        data = json.loads(raw)
    except UnicodeDecodeError:
        raise MalformedJsonError(None, "not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise MalformedJsonError(exc.pos, exc.msg) from None
    except RecursionError:
        raise MalformedJsonError(None, "nested too deeply") from None
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise InvalidRequestError(exc.errors(include_url=False)) from None


async def parse_body(raw: bytes, model: type[RetrieveRequest] = RetrieveRequest) -> RetrieveRequest:
    """Returns the validated request of a raw body; a large one (points as a JSON list takes most
    of a second) is parsed off the loop, though the parse still holds the GIL while it builds
    the lists (docs/benchmarks/service.md, F7)."""
    if len(raw) < PAUSE_GC_FROM_BYTES:
        return parse_request(raw, model)
    return await asyncio.to_thread(parse_request, raw, model)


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


async def answer(app, raw: bytes) -> bytes:
    """Returns the JSON answer to the raw body of a /retrieve request on ``app``.

    The answer is written by pydantic-core from the plain dicts ``retrieve`` returns (of the
    RetrieveResponse shape, which tests/service/test_retrieve.py validates).

    Raises:
        ServiceError: every client mistake (4xx, naming the field) and 503 before an index.
    """
    return to_json(await run(app, await parse_body(raw)))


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
    """Returns the JSON schemas of RetrieveRequest, SceneRequest and the models they use, by
    name, for the OpenAPI document's components (the routes read their bodies themselves, so
    FastAPI does not add them)."""
    out: dict[str, dict] = {}
    for model in (RetrieveRequest, SceneRequest):
        schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
        out.update(schema.pop("$defs", {}))
        out[model.__name__] = schema
    return out
