"""POST /retrieve/scene: a retrieval answered as a GLB scene of the placed top CADs.

The body is a /retrieve body plus ``include_points``; it goes through the retrieve route's
reading and pipeline (``service.routes.retrieve.read_request`` and ``run``), then
``service.scene.scene_glb`` writes the placed CADs with trimesh's glTF exporter.
"""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Request, Response

from service.cad_files import GLB_MEDIA_TYPE
from service.routes.deps import current_serving
from service.routes.retrieve import BODY_ERRORS, read_request, request_body_doc, run
from service.scene import scene_glb
from service.schemas import SceneRequest

router = APIRouter(tags=["retrieve"])
PATH = "/retrieve/scene"


@router.post(
    PATH,
    summary="retrieve, and answer a GLB scene of each object's top CAD placed in its box",
    response_class=Response,
    openapi_extra={"requestBody": request_body_doc(SceneRequest)},
    responses={
        200: {"content": {GLB_MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"},
                                           "example": "(binary glTF 2.0: magic glTF, version 2)"}},
              "description": "binary glTF 2.0: a node `object_<i>` per object, placed by its top "
                             "match's transform, with `extras` {object_index, cad_id, category, "
                             "score, confidence}; with `include_points`, nodes `points_<j>` "
                             "(extras {objects})"},
        **BODY_ERRORS,
    },
)
async def retrieve_scene(request: Request) -> Response:
    """The objects of a RetrieveRequest (plus ``include_points``) matched as by /retrieve; each
    object's top match placed in its box, as one GLB."""
    app = request.app
    body = await read_request(request, SceneRequest)
    serving = current_serving(app)  # one snapshot for the matches and the meshes placed
    response = await run(app, body, serving)
    # loading the CAD meshes and writing the GLB take milliseconds per object: off the loop
    glb = await asyncio.to_thread(scene_glb, serving, body, response, app.state.settings.max_points)
    return Response(glb, media_type=GLB_MEDIA_TYPE,
                    headers={"Content-Disposition": 'inline; filename="scene.glb"',
                             "X-Cadret-Index-Version": response["index_version"]})
