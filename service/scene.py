"""Scene export: the answer to a retrieval as one GLB, each object's top CAD placed in its box.

``scene_glb`` builds a ``trimesh.Scene`` and writes it with trimesh's glTF exporter: one node
``object_<i>`` per request object, placed by its top match's transform, whose ``extras`` hold
the object index, cad_id, category, score and confidence; the CAD's meshes (with the materials
the catalog has for it) hang below it. The points of the request can join as point clouds.
"""

from __future__ import annotations

import hashlib

import numpy as np

from service.cad_files import cad_record, cad_scene
from service.query import object_points


def _point_clouds(request, max_points: int) -> list[tuple[np.ndarray, list[int]]]:
    """Returns each distinct point cloud of the request with the objects that carry it (a scan
    sent once per object goes into the scene once)."""
    clouds: dict[str, tuple[np.ndarray, list[int]]] = {}
    for i, obj in enumerate(request.objects):
        pts = object_points(obj, max_points, f"objects[{i}]")
        if pts is None:
            continue
        key = hashlib.sha256(np.ascontiguousarray(pts).tobytes()).hexdigest()
        clouds.setdefault(key, (pts, []))[1].append(i)
    return list(clouds.values())


def build_scene(serving, request, response: dict, max_points: int):
    """Returns the ``trimesh.Scene`` of a retrieval answer (``response``, the RetrieveResponse
    dicts of ``request`` on ``serving``)."""
    import trimesh

    scene = trimesh.Scene()
    scene.metadata["index_version"] = response["index_version"]
    base = scene.graph.base_frame
    loaded: dict[str, trimesh.Scene] = {}
    for i, result in enumerate(response["results"]):
        node = f"object_{i}"
        top = result["matches"][0] if result["matches"] else None
        extras = {"object_index": i, "confidence": result["confidence"],
                  "cad_id": top and top["cad_id"], "category": top and top["category"],
                  "score": top and top["score"]}
        matrix = np.asarray(top["transform"], dtype=np.float64) if top else np.eye(4)
        scene.graph.update(frame_from=base, frame_to=node, matrix=matrix, metadata=extras)
        if top is None:
            continue
        cad_id = top["cad_id"]
        if cad_id not in loaded:
            loaded[cad_id] = cad_scene(serving, cad_record(serving, cad_id, f"objects[{i}]"))
        cad = loaded[cad_id]
        # a CAD placed twice shares its meshes: the GLB holds each once, referenced by both nodes
        for part in cad.graph.nodes_geometry:
            local, geom_name = cad.graph[part]
            key = f"{cad_id}/{geom_name}"
            if key not in scene.geometry:
                scene.geometry[key] = cad.geometry[geom_name]
            scene.graph.update(frame_from=node, frame_to=f"{node}/{part}", matrix=local, geometry=key)
    if getattr(request, "include_points", False):
        for j, (pts, owners) in enumerate(_point_clouds(request, max_points)):
            name = f"points_{j}"
            scene.add_geometry(trimesh.PointCloud(pts), node_name=name, geom_name=name,
                               metadata={"objects": owners})
    return scene


def scene_glb(serving, request, response: dict, max_points: int) -> bytes:
    """Returns the GLB (binary glTF 2.0) of ``build_scene``."""
    from trimesh.exchange.gltf import export_glb

    # trimesh's exporter itself: Scene.export refuses a scene without geometry, which is the
    # valid answer when no object has a match
    return export_glb(build_scene(serving, request, response, max_points))
