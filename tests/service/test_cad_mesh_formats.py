"""GET /cads/{synset}/{id}/mesh in its formats: the OBJ as the catalog has it, or one GLB with
the materials and textures embedded (real ShapeNet samples when ../shared/realdata is there)."""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import struct

import numpy as np
import pytest
import trimesh
from PIL import Image

GLB = "model/gltf-binary"


def _gltf(glb: bytes) -> tuple[dict, bytes]:
    """(JSON chunk, BIN chunk) of a GLB."""
    assert glb[:4] == b"glTF"
    n = struct.unpack("<I", glb[12:16])[0]
    header = json.loads(glb[20:20 + n])
    rest = glb[20 + n:]
    m = struct.unpack("<I", rest[:4])[0]
    return header, rest[8:8 + m]


def _embedded_images(glb: bytes) -> list[Image.Image]:
    header, binary = _gltf(glb)
    images = []
    for image in header.get("images", []):
        assert "uri" not in image  # self-contained: every image lives in the GLB's buffer
        view = header["bufferViews"][image["bufferView"]]
        start = view.get("byteOffset", 0)
        images.append(Image.open(io.BytesIO(binary[start:start + view["byteLength"]])))
    return images


def test_glb_is_the_obj_geometry_in_one_file(client, cad_db, db_ids):
    synset, model_id = db_ids[2].split("/")
    obj = client.get(f"/cads/{synset}/{model_id}/mesh")
    assert obj.status_code == 200 and obj.headers["content-type"] == "model/obj"
    glb = client.get(f"/cads/{synset}/{model_id}/mesh", params={"format": "glb"})
    assert glb.status_code == 200 and glb.headers["content-type"] == GLB
    reference = trimesh.load(io.BytesIO(obj.content), file_type="obj", force="mesh", process=False)
    got = trimesh.load(io.BytesIO(glb.content), file_type="glb").to_geometry()
    assert np.allclose(got.bounds, reference.bounds, atol=1e-6)
    assert len(got.faces) == len(reference.faces)
    assert got.area == pytest.approx(reference.area, rel=1e-6)
    # no material in the catalog: a plain grey non-metal, not glTF's default (black) metal
    (material,) = _gltf(glb.content)[0]["materials"]
    assert material["pbrMetallicRoughness"]["metallicFactor"] == 0.0


def test_unknown_formats_and_cads_are_json_errors(client, db_ids):
    synset, model_id = db_ids[0].split("/")
    r = client.get(f"/cads/{synset}/{model_id}/mesh", params={"format": "fbx"})
    assert r.status_code == 422 and r.json()["error"]["field"] == "query.format"
    r = client.get(f"/cads/{synset}/0000/mesh", params={"format": "glb"})
    assert r.status_code == 404 and r.json()["error"]["field"] == "cad_id"


def test_a_mesh_swapped_for_a_link_out_of_the_root_is_not_served_as_glb(make_client, cad_db, db_ids, tmp_path):
    root = tmp_path / "db"
    shutil.copytree(cad_db, root)
    client = make_client(cad_root=root)
    synset, model_id = db_ids[0].split("/")
    mesh = root / synset / model_id / "models" / "model_normalized.obj"
    outside = tmp_path / "outside.obj"
    shutil.copy(mesh, outside)
    mesh.unlink()
    os.symlink(outside, mesh)
    r = client.get(f"/cads/{synset}/{model_id}/mesh", params={"format": "glb"})
    assert r.status_code == 404 and r.headers["content-type"] == "application/json"
    assert str(tmp_path) not in r.text


# ------------------------------------------------------------------ real ShapeNet samples
TEXTURED = ("02818832/e91c2df09de0d4b1ed4d676215f46734", "04379243/142060f848466cad97ef9a13efb5e3f7")


def _textures_of(mtl: str) -> list[str]:
    """The distinct map_Kd files an MTL names (read independently of trimesh)."""
    return sorted({line.split(None, 1)[1].strip() for line in mtl.splitlines()
                   if re.match(r"\s*map_Kd\s", line)})


@pytest.fixture
def real_catalog(realdata, tmp_path):
    """A catalog of two textured ShapeNet v2 samples, copied under tmp (never into the repo)."""
    root = tmp_path / "shapenet"
    for cad_id in TEXTURED:
        found = [d / cad_id for d in (realdata / "shapenet-v2", realdata / "shapenet-v2-more") if (d / cad_id).is_dir()]
        if not found:
            pytest.skip(f"ShapeNet sample {cad_id} not in {realdata}")
        shutil.copytree(found[0], root / cad_id)
    return root


def test_real_shapenet_glb_embeds_its_textures(make_client, real_catalog, tmp_path):
    client = make_client(cad_root=real_catalog, cache_dir=tmp_path / "cache")
    for cad_id in TEXTURED:
        models = real_catalog / cad_id / "models"
        textures = _textures_of((models / "model_normalized.mtl").read_text())
        assert textures
        r = client.get(f"/cads/{cad_id}/mesh", params={"format": "glb"})
        assert r.status_code == 200 and r.headers["content-type"] == GLB
        images = _embedded_images(r.content)
        sizes = sorted(Image.open(models / t).size for t in textures)
        assert sorted(im.size for im in images) == sizes  # every texture, once
        header, _ = _gltf(r.content)
        pbr = [m["pbrMetallicRoughness"] for m in header["materials"]]
        assert any("baseColorTexture" in p for p in pbr)
        # MTL materials are Phong: non-metals in glTF (whose default metallic factor is 1)
        assert all(p["metallicFactor"] == 0.0 for p in pbr) and all(m["doubleSided"] for m in header["materials"])
        obj = client.get(f"/cads/{cad_id}/mesh")  # the OBJ itself, unchanged
        assert obj.status_code == 200 and obj.content == (models / "model_normalized.obj").read_bytes()


def test_a_texture_linked_out_of_the_model_folder_is_left_out(real_catalog, tmp_path):
    from readers.shapenet import load_cad_scene

    models = real_catalog / TEXTURED[1] / "models"
    (texture,) = _textures_of((models / "model_normalized.mtl").read_text())
    image = (models / texture).resolve()
    outside = tmp_path / "private.jpg"
    shutil.move(image, outside)
    os.symlink(outside, image)  # the model's texture now links out of its folder
    read: list = []
    glb = load_cad_scene(models / "model_normalized.obj", files=read).export(file_type="glb")
    assert _embedded_images(glb) == []
    assert read == [(models / "model_normalized.mtl").resolve()]  # what a ZIP would carry
    (models / texture).unlink()
    shutil.copy(outside, image)  # the same file inside the folder is embedded
    assert len(_embedded_images(load_cad_scene(models / "model_normalized.obj").export(file_type="glb"))) == 1


def test_real_shapenet_zip_holds_the_obj_with_its_mtl_and_textures(make_client, real_catalog, tmp_path):
    import zipfile

    client = make_client(cad_root=real_catalog, cache_dir=tmp_path / "cache")
    cad_id = TEXTURED[0]
    folder = real_catalog / cad_id
    r = client.get(f"/cads/{cad_id}/mesh", params={"format": "zip"})
    assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
    archive = zipfile.ZipFile(io.BytesIO(r.content))
    textures = _textures_of((folder / "models" / "model_normalized.mtl").read_text())
    expected = {"models/model_normalized.obj", "models/model_normalized.mtl"} | {
        os.path.normpath(os.path.join("models", t)) for t in textures}
    assert set(archive.namelist()) == expected and archive.namelist()[0] == "models/model_normalized.obj"
    for name in expected:
        assert archive.read(name) == (folder / name).read_bytes(), name
    # unpacked, the OBJ's references resolve: trimesh finds every texture (ShapeNet's `../images`
    # lies beside `models/`, which trimesh's default resolver refuses to leave)
    from trimesh.resolvers import FilePathResolver

    out = tmp_path / "unpacked"
    archive.extractall(out)
    scene = trimesh.load(out / "models" / "model_normalized.obj", process=False,
                         resolver=FilePathResolver(out / "models", allow_anywhere=True))
    images = {id(g.visual.material.image) for g in scene.geometry.values()
              if getattr(g.visual.material, "image", None) is not None}
    assert len(images) == len(textures)
