"""Index information and the admin rebuild endpoints."""

from __future__ import annotations

import os
from typing import Annotated

from fastapi import APIRouter, Header, Request
from fastapi.responses import JSONResponse

from service.errors import NotReadyError
from service.routes.deps import (
    AdminDep,
    ServingDep,
    SettingsDep,
    allowed_path,
    is_admin,
    parse_body,
)
from service.schemas import ErrorResponse, IndexInfo, JobInfo, RebuildRequest

router = APIRouter(tags=["index"])

_ADMIN_ERRORS = {
    401: {"model": ErrorResponse, "description": "missing or wrong bearer token"},
    403: {"model": ErrorResponse, "description": "admin disabled (no CADRET_ADMIN_TOKEN) or path not allowed"},
}


@router.get("/index", response_model=IndexInfo, summary="the live index")
async def index_info(serving: ServingDep, settings: SettingsDep,
                     authorization: Annotated[str | None, Header()] = None) -> IndexInfo:
    """The live index; file paths (checkpoint, catalog root, skipped meshes) only with the
    admin token: an anonymous client learns nothing of the host's folders."""
    from readers.shapenet import synset_name

    m = serving.manifest
    admin = is_admin(settings, authorization)
    cats = {}
    for synset, count in serving.index.categories().items():
        try:
            name = synset_name(synset)
        except ValueError:
            name = synset
        cats[synset] = {"name": name, "count": count}
    return IndexInfo(
        version=m.version,
        count=m.count,
        dimension=m.dimension,
        index_type=m.index_type,
        categories=cats,
        checkpoint={
            **({"path": str(serving.checkpoint_path)} if admin else {}),
            "content_hash": m.checkpoint_hash,
            "trained": m.checkpoint_trained,
            "record": serving.checkpoint_record,
        },
        catalog={**({"root": m.catalog_root} if admin else {}), "content_hash": m.catalog_hash},
        build_time=m.build_time,
        build_seconds=m.build_seconds,
        resolution=m.resolution,
        padding=m.padding,
        skipped=m.skipped if admin else [{"error": s.get("error", "")} for s in m.skipped],
        pid=os.getpid(),
    )


@router.post(
    "/index/rebuild",
    status_code=202,
    response_model=JobInfo,
    dependencies=[AdminDep],
    summary="start a background rebuild (admin)",
    responses={**_ADMIN_ERRORS, 409: {"model": ErrorResponse, "description": "a rebuild job is running"},
               422: {"model": ErrorResponse, "description": "malformed JSON or an unusable field (names it)"},
               503: {"model": ErrorResponse, "description": "the service is still starting"}},
    openapi_extra={"requestBody": {"required": False, "content": {
        "application/json": {"schema": RebuildRequest.model_json_schema()}}}},
)
async def rebuild(request: Request, settings: SettingsDep) -> JSONResponse:
    """Starts a rebuild job; the body (optional) is a RebuildRequest, read here after the
    token is checked, so a client without it learns nothing from the body's errors."""
    raw = await request.body()
    body = parse_body(raw, RebuildRequest) if raw.strip() else RebuildRequest()
    startup = request.app.state.startup
    if not startup.finished.is_set():
        # the startup build would swap its own index in after this job's: refuse, do not lose it
        raise NotReadyError(f"the service is still starting ({startup.describe()}); retry the rebuild once "
                            "/health/ready answers 200")
    current = request.app.state.holder.current
    base_root = current.cad_root if current else startup.cad_root
    base_ckpt = current.checkpoint_path if current else startup.checkpoint
    # the folders the service already serves are allowed implicitly
    implicit = tuple(p for p in (base_root, base_ckpt) if p is not None)
    cad_root = allowed_path(settings, body.cad_root, "cad_root", implicit) if body.cad_root else base_root
    checkpoint = (
        allowed_path(settings, body.checkpoint, "checkpoint", implicit) if body.checkpoint else base_ckpt
    )
    if cad_root is None or checkpoint is None:
        raise NotReadyError("the service has not resolved its CAD folder and checkpoint yet")
    job = request.app.state.jobs.start(cad_root, checkpoint, body.index_type or settings.index_type)
    return JSONResponse(job.to_json(), status_code=202, headers={"Location": f"/index/jobs/{job.id}"})


@router.get(
    "/index/jobs/{job_id}",
    response_model=JobInfo,
    dependencies=[AdminDep],
    summary="status and progress of a rebuild job (admin)",
    responses={**_ADMIN_ERRORS, 404: {"model": ErrorResponse}},
)
async def job_status(job_id: str, request: Request) -> dict:
    return request.app.state.jobs.get(job_id).to_json()
