"""Liveness, readiness and Prometheus metrics."""

from __future__ import annotations

import os

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse

from service.errors import error_json, error_responses
from service.schemas import LiveInfo, ReadyInfo

router = APIRouter(tags=["health"])


@router.get("/health/live", response_model=LiveInfo, summary="the process is up", responses=error_responses())
async def live() -> dict:
    return {"status": "live", "pid": os.getpid()}


@router.get(
    "/health/ready",
    summary="ready once an index is loaded (503 before)",
    response_model=ReadyInfo,
    responses=error_responses(503, descriptions={
        503: "no index yet (starting, building, or startup failed), or stopping (draining after SIGTERM)"}),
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
            "catalog": request.app.state.startup.catalog,
        }
    )


# HEAD too (the answer has no body): load balancers and uptime probes often send it
for _path, _endpoint in (("/health/live", live), ("/health/ready", ready)):
    router.add_api_route(_path, _endpoint, methods=["HEAD"], include_in_schema=False)


@router.get(
    "/metrics", summary="Prometheus metrics", response_class=Response,
    responses={200: {"content": {"text/plain": {"schema": {"type": "string"}, "example":
                                                "# TYPE cadret_index_size gauge\ncadret_index_size 3049.0\n"}}},
               **error_responses()},
)
async def metrics(request: Request) -> Response:
    body, content_type = request.app.state.metrics.render()
    return Response(content=body, media_type=content_type)
