"""Mesh loading: ShapeNet v1/v2 OBJ files (and anything trimesh reads) into one triangle mesh."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np


class MeshLoadError(Exception):
    """A mesh file could not be read or holds no usable triangle; the message names the file."""

    def __init__(self, path: str | os.PathLike, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"cannot load mesh {self.path}: {reason}")


def load_mesh(path: str | os.PathLike):
    """Returns one ``trimesh.Trimesh`` with all groups/materials of the file merged.

    Textures and materials are ignored (not even read); vertices are kept in file order
    (``process=False``) and faces with a repeated vertex index or zero area are dropped.
    ShapeNet v2 ``model_normalized.obj`` is already in the CAD frame (+Y up, -Z front).

    Raises:
        MeshLoadError: the file is missing, unreadable, or holds no non-degenerate triangle.
    """
    import trimesh  # heavy; imported here so `import geometry` stays light

    p = Path(path)
    if not p.is_file():
        raise MeshLoadError(p, "no such file")
    try:
        with warnings.catch_warnings():
            # trimesh warns about texture coordinates it cannot merge; textures are ignored here
            warnings.simplefilter("ignore", RuntimeWarning)
            loaded = trimesh.load(
                str(p), force="mesh", process=False, skip_materials=True, maintain_order=True
            )
    except Exception as exc:  # trimesh raises many types (ValueError, KeyError, IndexError, ...)
        raise MeshLoadError(p, f"{type(exc).__name__}: {exc}") from exc
    if isinstance(loaded, list):  # some loaders return a list of meshes
        loaded = trimesh.util.concatenate(loaded) if loaded else None
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshLoadError(p, "no triangle geometry in the file")
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    faces = np.asarray(loaded.faces, dtype=np.int64)
    if len(vertices) == 0 or len(faces) == 0:
        raise MeshLoadError(p, "the mesh has no faces")
    if not np.all(np.isfinite(vertices)):
        raise MeshLoadError(p, "non-finite vertex coordinates")
    faces = _drop_degenerate(vertices, faces)
    if len(faces) == 0:
        raise MeshLoadError(p, "every face is degenerate")
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)


def faces_within(faces: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Returns the faces (F', 3) whose three vertices are all ``inside`` ((V,) bool): the part of a
    scene mesh that is one segmented object, without the neighbours its edge triangles touch."""
    faces = np.asarray(faces)
    return faces[np.asarray(inside, dtype=bool)[faces].all(axis=1)]


def _drop_degenerate(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Returns the (F', 3) faces with three distinct in-range vertices and a non-zero area."""
    in_range = np.all((faces >= 0) & (faces < len(vertices)), axis=1)
    faces = faces[in_range]
    distinct = (
        (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    )
    faces = faces[distinct]
    tris = vertices[faces]
    cross = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    return faces[np.einsum("ij,ij->i", cross, cross) > 0.0]
