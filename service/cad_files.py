"""The files of the indexed CADs the service hands out: their meshes, found inside the catalog
root only; a CAD with its materials as one self-contained GLB, or its OBJ with its MTL and
textures as one ZIP.

Paths are resolved (links followed) on every request, so a link swapped in after indexing leads
nowhere outside the catalog root; the materials a mesh references are read only inside its
model's folder (``readers.shapenet.load_cad_scene``).
"""

from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

from readers.shapenet import load_cad_scene, model_folder
from service.errors import NotFoundError

GLB_MEDIA_TYPE = "model/gltf-binary"
ZIP_MEDIA_TYPE = "application/zip"


def cad_record(serving, cad_id: str, field: str = "cad_id"):
    """Returns the ``CadRecord`` of ``cad_id`` in the live index; NotFoundError naming ``field``."""
    try:
        return serving.index.record(cad_id)
    except KeyError:
        raise NotFoundError(f"no CAD {cad_id} in index {serving.version}", field) from None


def mesh_file(serving, rec) -> str:
    """Returns the resolved path of a CAD's mesh file; NotFoundError when it is missing or
    resolves outside the catalog root (the message names the CAD, never a folder)."""
    root = os.path.realpath(serving.cad_root)
    path = os.path.realpath(os.path.join(root, rec.mesh_path))
    if os.path.commonpath([root, path]) != root or not os.path.isfile(path):
        raise NotFoundError(f"the mesh of {rec.cad_id} is not available", "cad_id")
    return path


def cad_scene(serving, rec):
    """Returns a CAD's mesh with its materials as a ``trimesh.Scene`` (normalised CAD frame),
    ready for glTF (``as_gltf_materials``)."""
    return as_gltf_materials(load_cad_scene(mesh_file(serving, rec)))


def as_gltf_materials(scene):
    """Gives every mesh of ``scene`` a glTF material a viewer shows as the catalog means it.

    An OBJ's MTL material is Phong: as PBR it is a non-metal (glTF's default metallic factor is
    1, which renders a textured chair black), and double-sided, as ShapeNet's faces do not wind
    consistently. A mesh without material or colours gets a plain light-grey non-metal (glTF's
    default material is a white metal, black without an environment map)."""
    import trimesh
    from trimesh.visual.material import PBRMaterial

    for geom in scene.geometry.values():
        if not isinstance(geom, trimesh.Trimesh):
            continue
        if geom.visual.kind == "texture" and geom.visual.material is not None:
            pbr = geom.visual.material.to_pbr()
            if pbr.metallicFactor is None:
                pbr.metallicFactor = 0.0
            pbr.doubleSided = True
            geom.visual.material = pbr
        elif geom.visual.kind is None:
            geom.visual = trimesh.visual.TextureVisuals(material=PBRMaterial(
                name="cadret-default", baseColorFactor=[200, 200, 200, 255], metallicFactor=0.0,
                roughnessFactor=0.8, doubleSided=True))
    return scene


def cad_glb(serving, rec) -> bytes:
    """Returns a CAD as one GLB: its geometry with the materials and textures the catalog has
    for it embedded (trimesh's glTF exporter)."""
    return cad_scene(serving, rec).export(file_type="glb")


def cad_zip(serving, rec) -> bytes:
    """Returns a CAD's OBJ with the files its materials use (MTL, textures) as one ZIP, each at
    its path in the model's folder (``models/model_normalized.obj``, ``images/texture0.jpg``),
    so the OBJ's relative references resolve once unpacked. The files are those trimesh reads
    for the mesh, inside the model's folder only (``readers.shapenet.load_cad_scene``)."""
    mesh = Path(mesh_file(serving, rec))
    used: list[Path] = []
    load_cad_scene(mesh, files=used)
    folder = model_folder(mesh).resolve()
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in dict.fromkeys([mesh, *used]):  # each file once, the mesh first
            archive.write(path, path.relative_to(folder).as_posix())
    return out.getvalue()
