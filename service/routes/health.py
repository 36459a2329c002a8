"""Liveness, readiness and Prometheus metrics."""

from __future__ import annotations

import os

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse

from service.errors import error_json

router = APIRouter(tags=["health"])


@router.get("/health/live", summary="the process is up")
async def live() -> dict:
    return {"status": "live", "pid": os.getpid()}


@router.get(
    "/health/ready",
    summary="ready once an index is loaded (503 before)",
    responses={503: {"description": "no index yet (starting, building, or startup failed), or stopping"}},
)
async def ready(request: Request) -> JSONResponse:
    current = request.app.state.holder.current
    if request.app.state.draining:  # stopping: balancers should send elsewhere
        return error_json(503, "draining", "the process is stopping (SIGTERM): it finishes its requests")
    if current is None:
        return error_json(503, "not_ready", request.app.state.startup.describe())
    return JSONResponse(
        {
            "status": "ready",
            "index_version": current.version,
            "count": current.index.size,
            "checkpoint_trained": current.trained,
            "pid": os.getpid(),  # which server process answered (CADRET_PROCESSES > 1)
        }
    )


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
async def metrics(request: Request) -> Response:
    body, content_type = request.app.state.metrics.render()
    return Response(content=body, media_type=content_type)
