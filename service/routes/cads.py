"""CAD metadata and mesh files of the live index."""

from __future__ import annotations

import asyncio
import os
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response
from fastapi.responses import FileResponse

from service.cad_files import (
    GLB_MEDIA_TYPE,
    ZIP_MEDIA_TYPE,
    cad_glb,
    cad_record,
    cad_zip,
    mesh_file,
)
from service.errors import error_responses
from service.routes.deps import ServingDep
from service.schemas import CadInfo

router = APIRouter(tags=["cads"])


def _record(serving, synset: str, model_id: str):
    return cad_record(serving, f"{synset}/{model_id}")


_CAD_ERRORS = error_responses(404, 503, descriptions={404: "no CAD of that id in the live index"})


@router.get("/cads/{synset}/{model_id}", response_model=CadInfo, summary="metadata of one indexed CAD",
            responses=_CAD_ERRORS)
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
    summary="the CAD's mesh: its OBJ file, one GLB with its materials and textures, or a ZIP "
    "of the OBJ with its MTL and textures",
    response_class=FileResponse,
    responses={
        200: {"content": {"model/obj": {"schema": {"type": "string"},
                                        "example": "v -0.25 -0.37 0.26\nv 0.25 -0.37 0.26\nv 0.0 0.37 -0.24\n"
                                                   "f 1 2 3\n"},
                          GLB_MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"},
                                           "example": "(binary glTF 2.0)"},
                          ZIP_MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"},
                                           "example": "(a ZIP of model_normalized.obj, .mtl and images/)"}},
              "description": "`format=obj`: the catalog's OBJ file; `format=glb`: one self-contained "
                             "binary glTF (geometry, materials, textures embedded); `format=zip`: "
                             "the OBJ with its MTL and textures at their paths in the model folder"},
        **error_responses(404, 422, 503, descriptions={
            404: "no CAD of that id, or its mesh file is gone",
            422: "`format` is not `obj`, `glb` or `zip`"}),
    },
)
async def cad_mesh(
    synset: str, model_id: str, serving: ServingDep,
    format: Annotated[Literal["obj", "glb", "zip"], Query(
        description="`obj`: the file as the catalog has it; `glb`: one file with the materials "
        "and textures the catalog has for it (real ShapeNet: MTL + images) embedded; `zip`: the "
        "OBJ with its MTL and textures")] = "obj",
) -> Response:
    rec = _record(serving, synset, model_id)
    if format != "obj":
        # reading the OBJ and its textures takes tens of milliseconds: off the event loop
        build, media_type = (cad_glb, GLB_MEDIA_TYPE) if format == "glb" else (cad_zip, ZIP_MEDIA_TYPE)
        data = await asyncio.to_thread(build, serving, rec)
        name = f"{rec.synset}_{rec.model_id}.{format}"
        return Response(data, media_type=media_type,
                        headers={"Content-Disposition": f'attachment; filename="{name}"'})
    # the recorded file, resolved on every request: a link swapped in later leads nowhere else
    path = mesh_file(serving, rec)
    return FileResponse(path, media_type="model/obj", filename=os.path.basename(path))
