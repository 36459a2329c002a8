"""POST /retrieve: scanned objects in, ranked CADs with scores and placements out.

One function, ``answer``, turns the raw request body into the JSON answer. Two entries call
it: the FastAPI route (what the OpenAPI document describes) and ``RetrieveEntry``, a pure ASGI
layer in front of FastAPI that takes every ``POST /retrieve`` before FastAPI's middleware
stack, routing and dependency solving. Those cost ~0.3 ms of CPU per request, more than the
rest of a one-object request besides the encoder: the same app with the encoder call cached
answered 1,603-1,767 requests/s on one core through FastAPI and 3,805-4,001 through the direct
entry (wrk, 16 connections; docs/benchmarks/service.md, fifth session). The direct entry sits
inside the metrics and body-limit middlewares (service/app.py), so it is counted, timed and
limited as every route is, and its errors are the same JSON errors (service/errors.py).
"""

from __future__ import annotations

import asyncio
import gc
import json
import logging

import numpy as np
from fastapi import APIRouter, Request, Response
from pydantic import ValidationError
from pydantic_core import to_json

from geometry import GridSpec
from service.batcher import Search
from service.errors import (
    InvalidRequestError,
    LimitExceededError,
    MalformedJsonError,
    ServiceError,
    internal_error_response,
    service_error_response,
)
from service.query import query_grid, ranked_matches, search_filters, stacked
from service.routes.deps import current_serving
from service.schemas import ErrorResponse, RetrieveRequest, RetrieveResponse
from service.settings import Settings

log = logging.getLogger("cadret.service")
router = APIRouter(tags=["retrieve"])
PATH = "/retrieve"
_JSON_HEADERS = [(b"content-type", b"application/json")]


def _check_limits(body: RetrieveRequest, settings: Settings) -> None:
    if len(body.objects) > settings.max_objects:
        raise LimitExceededError(
            f"objects: {len(body.objects)} objects, more than CADRET_MAX_OBJECTS = {settings.max_objects}",
            "objects",
        )
    if body.top_k > settings.max_top_k:
        raise LimitExceededError(
            f"top_k: {body.top_k} is more than CADRET_MAX_TOP_K = {settings.max_top_k}", "top_k"
        )


# bodies from this size on are parsed with the cyclic garbage collector paused (parse_request)
PAUSE_GC_FROM_BYTES = 1 << 20


def parse_request(raw: bytes) -> RetrieveRequest:
    """Returns the validated request of a raw body (read as JSON, whatever its content-type).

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
        return _parse(raw)
    gc.disable()
    try:
        return _parse(raw)
    finally:
        gc.enable()


def _parse(raw: bytes) -> RetrieveRequest:
    try:
        return RetrieveRequest.model_validate_json(raw)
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
    try:
        return RetrieveRequest.model_validate(data)
    except ValidationError as exc:
        raise InvalidRequestError(exc.errors(include_url=False)) from None


async def answer(app, raw: bytes) -> bytes:
    """Returns the JSON answer to the raw body of a /retrieve request on ``app``.

    Embeds every object and searches the index; all objects are answered by one index version.
    The answer is written once, by pydantic-core from plain dicts of the RetrieveResponse
    shape (tests/service/test_retrieve.py validates it against the model), which writes the
    16 floats of each transform 7x faster than json.dumps (docs/benchmarks/service.md).

    Raises:
        ServiceError: every client mistake (4xx, naming the field) and 503 before an index.
    """
    body = parse_request(raw)
    settings: Settings = app.state.settings
    serving = current_serving(app)
    _check_limits(body, settings)
    allowed, excluded = search_filters(body, serving.index, serving.version)
    spec = GridSpec(resolution=serving.manifest.resolution, padding=serving.manifest.padding)

    def grids():
        return [
            query_grid(obj, spec, settings.max_points, f"objects[{i}]") for i, obj in enumerate(body.objects)
        ]

    # cropping 100k points costs milliseconds: keep it off the event loop when points come
    has_points = any(not hasattr(o, "voxels") for o in body.objects)
    queries = await asyncio.to_thread(grids) if has_points else grids()
    occ = stacked([q.occupancy for q in queries])  # (Q, R, R, R)
    scale = stacked([q.scale for q in queries]).astype(np.float32)  # (Q, 3)
    # embedded and searched with the other requests of its micro-batch
    search = Search(serving.index, body.top_k, allowed, excluded)
    _, scores, rows = await app.state.batcher.embed(serving.encoder, occ, scale, search)
    app.state.metrics.objects.inc(len(queries))

    per_query = ranked_matches(serving.index, queries, scores, rows)
    return to_json({"index_version": serving.version, "results": [{"matches": ms} for ms in per_query]})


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
    returns its most similar CADs; the body is a RetrieveRequest. (Served by RetrieveEntry in
    the running app; this route documents the API and answers where that entry is absent.)"""
    return Response(await answer(request.app, await request.body()), media_type="application/json")


def request_schemas() -> dict[str, dict]:
    """Returns the JSON schemas of RetrieveRequest and the models it uses, by name, for the
    OpenAPI document's components (the route reads its body itself, so FastAPI does not add
    them)."""
    schema = RetrieveRequest.model_json_schema(ref_template="#/components/schemas/{model}")
    defs = schema.pop("$defs", {})
    return {**defs, "RetrieveRequest": schema}


class RetrieveEntry:
    """Pure ASGI layer answering ``POST /retrieve`` with ``answer``; everything else goes on to
    ``app`` (the FastAPI stack).

    Args:
        app: the next ASGI layer. service_app: the FastAPI app (its state: settings, index,
            batcher, metrics), which includes ``router`` without a prefix.
    """

    def __init__(self, app, service_app) -> None:
        self.app = app
        self.service_app = service_app
        # the metrics label requests by scope["route"].path, as FastAPI's routing sets it
        self.route = next(r for r in router.routes if r.path == PATH)

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http" or scope["method"] != "POST" or scope["path"] != PATH:
            await self.app(scope, receive, send)
            return
        scope["route"] = self.route
        chunks = []
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return  # the client went away
            chunks.append(message.get("body", b""))
            if not message.get("more_body", False):
                break
        try:
            payload = await answer(self.service_app, b"".join(chunks))
        except ServiceError as exc:
            await service_error_response(exc)(scope, receive, send)
            return
        except Exception:
            log.exception("POST /retrieve failed")
            await internal_error_response()(scope, receive, send)
            return
        await send({
            "type": "http.response.start",
            "status": 200,
            "headers": [*_JSON_HEADERS, (b"content-length", b"%d" % len(payload))],
        })
        await send({"type": "http.response.body", "body": payload})
