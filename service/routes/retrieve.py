"""POST /retrieve: scanned objects in, ranked CADs with scores and placements out."""

from __future__ import annotations

import asyncio

import numpy as np
from fastapi import APIRouter, Request, Response
from pydantic_core import to_json

from geometry import GridSpec
from service.batcher import Search
from service.errors import LimitExceededError
from service.query import query_grid, ranked_matches, search_filters
from service.routes.deps import ServingDep
from service.schemas import ErrorResponse, RetrieveRequest, RetrieveResponse
from service.settings import Settings, SettingsDep

router = APIRouter(tags=["retrieve"])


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


@router.post(
    "/retrieve",
    response_model=RetrieveResponse,
    summary="retrieve the most similar CADs for each object",
    responses={
        413: {"model": ErrorResponse, "description": "body larger than CADRET_MAX_BODY_BYTES"},
        422: {"model": ErrorResponse, "description": "malformed or out-of-limit input (names the field)"},
        503: {"model": ErrorResponse, "description": "no index loaded yet"},
    },
)
async def retrieve(
    body: RetrieveRequest, request: Request, settings: SettingsDep, serving: ServingDep
) -> Response:
    """Embeds every object and searches the index; all objects are answered by one index version.

    The answer is written as JSON once, by pydantic-core from plain dicts of the
    RetrieveResponse shape (tests/service/test_retrieve.py validates it against the model):
    returning a Response spares FastAPI's re-validation and re-serialisation of every match,
    and pydantic-core writes the 16 floats of each transform 7x faster than json.dumps
    (docs/benchmarks/service.md)."""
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
    occ = np.stack([q.occupancy for q in queries])  # (Q, R, R, R)
    scale = np.stack([q.scale for q in queries]).astype(np.float32)  # (Q, 3)
    # embedded and searched in the encoder thread, with the other requests of its micro-batch
    search = Search(serving.index, body.top_k, allowed, excluded)
    _, scores, rows = await request.app.state.batcher.embed(serving.encoder, occ, scale, search)
    request.app.state.metrics.objects.inc(len(queries))

    per_query = ranked_matches(serving.index, queries, scores, rows)
    answer = {"index_version": serving.version, "results": [{"matches": ms} for ms in per_query]}
    return Response(to_json(answer), media_type="application/json")
