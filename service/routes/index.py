"""Index information, the admin rebuild endpoints, and index versions as aliases (list, roll
back, pin, snapshot export and import: service/versions.py)."""

from __future__ import annotations

import asyncio
import logging
import os
import uuid
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Header, Request
from fastapi.responses import JSONResponse, StreamingResponse

from index.store import IndexCorruptError, IndexMismatchError
from readers.snapshot import SnapshotError
from service import versions
from service.errors import (
    InvalidInputError,
    NotFoundError,
    NotReadyError,
    VersionUnusableError,
    error_responses,
)
from service.request_id import current_request_id
from service.routes.deps import (
    AdminDep,
    ServingDep,
    SettingsDep,
    allowed_path,
    is_admin,
    parse_json,
)
from service.schemas import (
    IndexInfo,
    JobInfo,
    RebuildRequest,
    RollbackRequest,
    RollbackResult,
    SnapshotImported,
    VersionEntry,
    VersionList,
)

log = logging.getLogger("cadret.service")
router = APIRouter(tags=["index"])

@router.get("/index", response_model=IndexInfo, summary="the live index", responses=error_responses(503))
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
    responses=error_responses(401, 403, 409, 413, 422, 503, descriptions={
        403: "admin disabled (CADRET_ADMIN_TOKEN not set), or a folder outside CADRET_ALLOWED_ROOTS",
        422: "the body is not JSON or not a RebuildRequest, or a folder that does not exist",
        503: "the service is still starting, or has no CAD folder and checkpoint yet"}),
    openapi_extra={"requestBody": {"required": False, "content": {
        "application/json": {"schema": {"$ref": "#/components/schemas/RebuildRequest"}}}}},
)
async def rebuild(request: Request, settings: SettingsDep) -> JSONResponse:
    """Starts a rebuild job; the body (optional) is a RebuildRequest, read here after the
    token is checked, so a client without it learns nothing from the body's errors."""
    raw = await request.body()
    body = parse_json(raw, RebuildRequest) if raw.strip() else RebuildRequest()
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


def request_schemas() -> dict[str, dict]:
    """Returns the JSON schema of RebuildRequest for the OpenAPI document's components (the
    rebuild route reads its body itself, after the token check, so FastAPI does not add it)."""
    return {RebuildRequest.__name__: RebuildRequest.model_json_schema(ref_template="#/components/schemas/{model}")}


@router.get(
    "/index/jobs/{job_id}",
    response_model=JobInfo,
    dependencies=[AdminDep],
    summary="status and progress of a rebuild job (admin)",
    responses=error_responses(401, 403, 404, descriptions={404: "no rebuild job of that id"}),
)
async def job_status(job_id: str, request: Request) -> dict:
    return request.app.state.jobs.get(job_id).to_json()


# ------------------------------------------------------------------ versions as aliases
SNAPSHOTS_PATH = "/index/snapshots"


def _served(request: Request) -> str | None:
    current = request.app.state.holder.current
    return current.version if current else None


@router.get("/index/versions", response_model=VersionList, dependencies=[AdminDep],
            summary="the stored index versions (admin)", responses=error_responses(401, 403))
async def list_versions(request: Request, settings: SettingsDep) -> dict:
    """Every version the store keeps, oldest first: count, checkpoint and catalog hashes,
    creation time, whether it is live (the store's CURRENT) and pinned."""
    return await asyncio.to_thread(versions.describe, settings, _served(request))


@router.post(
    "/index/rollback", response_model=RollbackResult, dependencies=[AdminDep],
    summary="make a stored version live in every process (admin)",
    responses=error_responses(401, 403, 404, 409, 413, 422, 503, descriptions={
        404: "no such version", 409: "a rebuild job runs, or the version cannot be loaded here "
        "(damaged, or its checkpoint is gone)", 422: "not a rollback request (names the field)",
        503: "the service is still starting"}),
)
async def rollback(request: Request, settings: SettingsDep, body: RollbackRequest) -> dict:
    """Loads the version (checksums verified), swaps it in as rebuilds do (a request in flight
    keeps the version it started with), then moves CURRENT: the other processes follow within
    about CADRET_FOLLOW_INTERVAL_S."""
    if not request.app.state.startup.finished.is_set():
        raise NotReadyError("the service is still starting; roll back once /health/ready answers 200")
    state = request.app.state
    return await asyncio.to_thread(versions.rollback, settings, state.holder, state.jobs, state.metrics,
                                   body.version)


@router.get("/index/versions/{version}", response_model=VersionEntry, dependencies=[AdminDep],
            summary="one stored index version (admin)",
            responses=error_responses(401, 403, 404, descriptions={404: "no such version"}))
async def get_version(version: str, request: Request, settings: SettingsDep) -> dict:
    return await asyncio.to_thread(versions.find, settings, version, _served(request))


@router.post("/index/versions/{version}/pin", response_model=VersionEntry, dependencies=[AdminDep],
             summary="keep a version through pruning (admin)",
             responses=error_responses(401, 403, 404, descriptions={404: "no such version"}))
async def pin(version: str, request: Request, settings: SettingsDep) -> dict:
    return await asyncio.to_thread(versions.set_pin, settings, version, True, _served(request))


@router.delete("/index/versions/{version}/pin", response_model=VersionEntry, dependencies=[AdminDep],
               summary="let pruning delete a version again (admin)",
               responses=error_responses(401, 403, 404, descriptions={404: "no such version"}))
async def unpin(version: str, request: Request, settings: SettingsDep) -> dict:
    return await asyncio.to_thread(versions.set_pin, settings, version, False, _served(request))


@router.get(
    "/index/versions/{version}/snapshot", dependencies=[AdminDep], response_class=StreamingResponse,
    summary="a self-checking archive of a version (admin)",
    responses={200: {"content": {"application/x-tar": {"schema": {"type": "string", "format": "binary"},
                                                       "example": "(tar: SNAPSHOT.json first)"}},
                     "description": "tar: SNAPSHOT.json (sha256 and size of each member), "
                     "manifest.json and the index files"},
               **error_responses(401, 403, 404, 409, descriptions={
                   404: "no such version", 409: "the stored version is damaged"})},
)
async def snapshot(version: str, settings: SettingsDep) -> StreamingResponse:
    store = versions.store_of(settings)
    try:
        size, chunks = await asyncio.to_thread(store.snapshot, version)
    except KeyError:
        raise NotFoundError(f"no index version {version!r} in the store", "version") from None
    except (IndexCorruptError, IndexMismatchError) as exc:
        raise VersionUnusableError(f"version {version!r} cannot be exported: {exc}", "version") from None
    return StreamingResponse(
        chunks, media_type="application/x-tar",
        headers={"Content-Length": str(size),
                 "Content-Disposition": f'attachment; filename="cadret-index-{version}.tar"'},
    )


@router.post(
    SNAPSHOTS_PATH, status_code=201, response_model=SnapshotImported, dependencies=[AdminDep],
    summary="upload a snapshot archive into the store (admin)",
    openapi_extra={"requestBody": {"required": True, "content": {"application/x-tar": {
        "schema": {"type": "string", "format": "binary"}, "example": "(a tar from GET /index/versions/{v}/snapshot)"}}}},
    responses={200: {"model": SnapshotImported, "description": "the store held it already"},
               **error_responses(401, 403, 409, 413, 422, descriptions={
                   409: "another version of that name is stored",
                   413: "larger than CADRET_MAX_SNAPSHOT_BYTES",
                   422: "snapshot_damaged (checksums, sizes, members) or snapshot_foreign (no cadret "
                   "index snapshot, another store format, a checkpoint this service does not have)"})},
)
async def upload_snapshot(request: Request, settings: SettingsDep) -> JSONResponse:
    """Streams the body to a file beside the store, verifies it (nothing is adopted before
    every check passed) and adds its version, not live: POST /index/rollback makes it so."""
    folder = Path(settings.index_dir) / ".uploads"
    folder.mkdir(parents=True, exist_ok=True)
    upload = folder / f"{os.getpid()}-{uuid.uuid4().hex}.tar"
    try:
        size = 0
        with open(upload, "wb") as handle:
            async for chunk in request.stream():
                size += len(chunk)
                handle.write(chunk)
        if size == 0:
            raise InvalidInputError("body: empty; send the snapshot archive (application/x-tar)", "body")
        entry, added = await asyncio.to_thread(versions.import_upload, settings, upload, _served(request))
    except SnapshotError as exc:
        request.app.state.metrics.snapshot_imports.labels("refused").inc()
        log.warning("snapshot upload refused (request %s): %s", current_request_id(), exc)
        raise
    finally:
        upload.unlink(missing_ok=True)
    request.app.state.metrics.snapshot_imports.labels("added" if added else "present").inc()
    return JSONResponse({"version": entry, "added": added}, status_code=201 if added else 200,
                        headers={"Location": f"/index/versions/{entry['version']}"})
