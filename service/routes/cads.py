"""CAD metadata and mesh files of the live index."""

from __future__ import annotations

import os

from fastapi import APIRouter
from fastapi.responses import FileResponse

from service.errors import NotFoundError, error_responses
from service.routes.deps import ServingDep
from service.schemas import CadInfo

router = APIRouter(tags=["cads"])


def _record(serving, synset: str, model_id: str):
    try:
        return serving.index.record(f"{synset}/{model_id}")
    except KeyError:
        raise NotFoundError(f"no CAD {synset}/{model_id} in index {serving.version}", "cad_id") from None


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
    summary="the CAD's mesh file (OBJ, normalised ShapeNet frame)",
    response_class=FileResponse,
    responses={200: {"content": {"model/obj": {"schema": {"type": "string"},
                                               "example": "v -0.25 -0.37 0.26\nv 0.25 -0.37 0.26\nv 0.0 0.37 -0.24\n"
                                                          "f 1 2 3\n"}}},
               **error_responses(404, 503, descriptions={404: "no CAD of that id, or its mesh file is gone"})},
)
async def cad_mesh(synset: str, model_id: str, serving: ServingDep) -> FileResponse:
    rec = _record(serving, synset, model_id)
    root = os.path.realpath(serving.cad_root)
    # the recorded file, resolved on every request: a link swapped in later leads nowhere else
    path = os.path.realpath(os.path.join(root, rec.mesh_path))
    if os.path.commonpath([root, path]) != root or not os.path.isfile(path):
        raise NotFoundError(f"the mesh of {rec.cad_id} is not available", "cad_id")
    return FileResponse(path, media_type="model/obj", filename=os.path.basename(path))
