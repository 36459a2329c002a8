"""CAD metadata and mesh files of the live index."""

from __future__ import annotations

import asyncio
import os
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response
from fastapi.responses import FileResponse

from service.cad_files import GLB_MEDIA_TYPE, cad_glb, cad_record, mesh_file
from service.routes.deps import ServingDep
from service.schemas import ErrorResponse

router = APIRouter(tags=["cads"])


def _record(serving, synset: str, model_id: str):
    return cad_record(serving, f"{synset}/{model_id}")


@router.get("/cads/{synset}/{model_id}", summary="metadata of one indexed CAD")
async def cad(synset: str, model_id: str, serving: ServingDep) -> dict:
    rec = _record(serving, synset, model_id)
    return {
        "cad_id": rec.cad_id,
        "synset": rec.synset,
        "model_id": rec.model_id,
        "category": rec.category,
        "center": list(rec.center),
        "extents": list(rec.extents),
        "mesh": f"/cads/{rec.synset}/{rec.model_id}/mesh",
        "index_version": serving.version,
    }


@router.get(
    "/cads/{synset}/{model_id}/mesh",
    summary="the CAD's mesh: its OBJ file, or one GLB with its materials and textures",
    response_class=FileResponse,
    responses={
        200: {"content": {"model/obj": {}, GLB_MEDIA_TYPE: {}},
              "description": "`format=obj`: the catalog's OBJ file; `format=glb`: one self-contained "
                             "binary glTF (geometry, materials, textures embedded)"},
        404: {"model": ErrorResponse, "description": "no such CAD, or its mesh is not available"},
        422: {"model": ErrorResponse, "description": "`format` is neither `obj` nor `glb`"},
        503: {"model": ErrorResponse, "description": "no index loaded yet"},
    },
)
async def cad_mesh(
    synset: str, model_id: str, serving: ServingDep,
    format: Annotated[Literal["obj", "glb"], Query(
        description="`obj`: the file as the catalog has it; `glb`: one file with the materials "
        "and textures the catalog has for it (real ShapeNet: MTL + images) embedded")] = "obj",
) -> Response:
    rec = _record(serving, synset, model_id)
    if format == "glb":
        # reading the OBJ and its textures takes tens of milliseconds: off the event loop
        data = await asyncio.to_thread(cad_glb, serving, rec)
        name = f"{rec.synset}_{rec.model_id}.glb"
        return Response(data, media_type=GLB_MEDIA_TYPE,
                        headers={"Content-Disposition": f'attachment; filename="{name}"'})
    # the recorded file, resolved on every request: a link swapped in later leads nowhere else
    path = mesh_file(serving, rec)
    return FileResponse(path, media_type="model/obj", filename=os.path.basename(path))
