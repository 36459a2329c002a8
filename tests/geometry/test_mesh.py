"""Mesh loading: several groups merged, degenerate faces dropped, bad files -> MeshLoadError."""

from __future__ import annotations

import numpy as np
import pytest

from geometry import MeshLoadError, load_mesh

TWO_GROUPS_OBJ = """# two groups, two materials, texture coordinates, one degenerate face
mtllib missing.mtl
v 0 0 0
v 1 0 0
v 0 1 0
v 0 0 1
v 1 1 1
vt 0 0
vt 1 0
vt 0 1
g seat
usemtl wood
f 1/1 2/2 3/3
f 1/1 1/1 2/2
g back
usemtl fabric
f 1/1 2/2 4/3
f 2 3 5
"""


def test_obj_groups_merged_and_degenerate_dropped(tmp_path):
    path = tmp_path / "model.obj"
    path.write_text(TWO_GROUPS_OBJ)
    mesh = load_mesh(path)
    assert len(mesh.faces) == 3  # the face 1 1 2 is dropped
    tris = {tuple(sorted(map(tuple, mesh.vertices[f]))) for f in mesh.faces}
    assert ((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)) in tris
    assert ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (1.0, 1.0, 1.0)) in tris


def test_missing_file_names_the_file(tmp_path):
    path = tmp_path / "nope.obj"
    with pytest.raises(MeshLoadError, match="nope.obj"):
        load_mesh(path)


@pytest.mark.parametrize(
    "content",
    ["", "# only a comment\n", "v 0 0 0\nv 1 0 0\n", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"],
    ids=["empty", "comment", "no-faces", "collinear"],
)
def test_empty_or_degenerate_mesh_raises(tmp_path, content):
    path = tmp_path / "bad.obj"
    path.write_text(content)
    with pytest.raises(MeshLoadError, match="bad.obj"):
        load_mesh(path)


def test_garbage_file_raises(tmp_path):
    path = tmp_path / "garbage.ply"
    path.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\nend_header\n\x00\x01")
    with pytest.raises(MeshLoadError, match="garbage.ply"):
        load_mesh(path)


def test_real_shapenet_meshes_load(shapenet_models):
    for path in shapenet_models:
        mesh = load_mesh(path)
        assert len(mesh.faces) > 100
        v = mesh.vertices[np.unique(mesh.faces)]
        # ShapeNet v2 normalisation: bounding-box diagonal 1
        assert np.linalg.norm(v.max(axis=0) - v.min(axis=0)) == pytest.approx(1.0, abs=2e-3)
