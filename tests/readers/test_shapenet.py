"""ShapeNet catalogs (v1 and v2 layouts), bundled synset names, taxonomy override, lookups."""

from __future__ import annotations

import json

import pytest

from readers.shapenet import read_catalog, read_taxonomy, resolve_category, synset_name


def test_bundled_table_has_the_55_core_categories(realdata):
    from readers.shapenet import _bundled

    names, _ = _bundled()
    assert len(names) == 55
    # same synsets as the pytorch3d v2 dictionary (a public copy of the ShapeNetCore list)
    reference = json.loads((realdata / "shapenet-meta" / "shapenet_synset_dict_v2.json").read_text())
    assert set(names) == set(reference)


def test_names_and_resolution():
    assert synset_name("03001627") == "chair"
    assert synset_name("02747177") == "trash bin"
    assert resolve_category("chair") == "03001627"
    assert resolve_category("Trash Can") == "02747177"
    assert resolve_category("couch") == "04256520"
    assert resolve_category("04379243") == "04379243"
    with pytest.raises(ValueError, match="category"):
        resolve_category("spaceship")
    with pytest.raises(ValueError, match="synset"):
        synset_name("12345678")


def test_real_v2_catalog(realdata):
    entries = read_catalog(realdata / "shapenet-v2")
    assert [e.cad_id for e in entries] == sorted(e.cad_id for e in entries)
    assert len(entries) == 6
    cats = sorted({e.category for e in entries})
    assert cats == ["chair", "table", "trash bin"]
    for e in entries:
        assert e.cad_id == f"{e.synset}/{e.model_id}"
        assert e.mesh_path.is_file() and e.mesh_path.name == "model_normalized.obj"
        assert e.solid_binvox_path.is_file()


def test_v1_layout_and_taxonomy(tmp_path, realdata):
    for synset, model in [("03001627", "b"), ("03001627", "a"), ("99999999", "x"), ("04379243", "t")]:
        d = tmp_path / synset / model
        d.mkdir(parents=True)
        (d / "model.obj").write_text("v 0 0 0\n")
    (tmp_path / "03001627" / "no_mesh").mkdir()
    (tmp_path / "README").write_text("not a synset")
    entries = read_catalog(tmp_path)
    assert [e.cad_id for e in entries] == ["03001627/a", "03001627/b", "04379243/t", "99999999/x"]
    assert entries[-1].category == "99999999"  # unknown synset: the id stands in
    # a taxonomy at the root names synsets outside the 55 core categories
    (tmp_path / "taxonomy.json").write_text(
        json.dumps([{"synsetId": "99999999", "name": "widget,gadget", "children": []},
                    {"synsetId": "04379243", "name": "table", "children": []}])
    )
    entries = read_catalog(tmp_path)
    assert entries[-1].category == "widget" and entries[2].category == "table"
    real = read_taxonomy(realdata / "shapenet-meta" / "taxonomy.json")
    assert real["03001627"] == "chair" and len(real) > 300


def test_missing_root(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_catalog(tmp_path / "absent")


def test_catalog_layouts_without_realdata(tmp_path):
    """v2 before v1 in one folder, linked model and synset folders followed, stray files and
    mesh-less folders ignored; entries sorted by cad_id, mesh paths under the given root."""
    def mesh(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("v 0 0 0\n")

    mesh(tmp_path / "03001627" / "b" / "model.obj")
    mesh(tmp_path / "03001627" / "a" / "models" / "model_normalized.obj")
    mesh(tmp_path / "03001627" / "a" / "model.obj")  # both layouts: v2 wins
    (tmp_path / "03001627" / "empty").mkdir()
    (tmp_path / "03001627" / "notes.txt").write_text("a stray file")
    (tmp_path / "12345678").write_text("a file named like a synset")
    (tmp_path / "elsewhere" / "c").mkdir(parents=True)
    mesh(tmp_path / "elsewhere" / "c" / "model.obj")
    (tmp_path / "03001627" / "c").symlink_to(tmp_path / "elsewhere" / "c")
    mesh(tmp_path / "outside" / "04379243" / "t" / "model.obj")
    (tmp_path / "04379243").symlink_to(tmp_path / "outside" / "04379243")
    entries = read_catalog(tmp_path)
    assert [e.cad_id for e in entries] == ["03001627/a", "03001627/b", "03001627/c", "04379243/t"]
    assert entries[0].mesh_path == tmp_path / "03001627" / "a" / "models" / "model_normalized.obj"
    assert entries[2].mesh_path == tmp_path / "03001627" / "c" / "model.obj"
    assert [e.category for e in entries] == ["chair", "chair", "chair", "table"]
    assert all(e.mesh_path.is_file() for e in entries)


def test_real_shapenet_models_have_no_metric_extents(realdata):
    from readers.shapenet import read_metric_extents

    entries = read_catalog(realdata / "shapenet-v2")
    assert entries and all(read_metric_extents(e.mesh_path) is None for e in entries)


def test_metric_extents_come_from_the_sidecar_and_are_none_when_absent_or_bad(tmp_path):
    import numpy as np

    from readers.shapenet import SIZE_SIDECAR, read_metric_extents, read_metric_extents_of
    from synth.cads import generate_database

    root = tmp_path / "db"
    generate_database(root, count=3, seed=0, workers=1)
    entries = read_catalog(root)
    for e in entries:
        params = json.loads((e.mesh_path.parent / "model_normalized.params.json").read_text())
        assert read_metric_extents(e.mesh_path) == tuple(params["metric_extents"])
    mesh = tmp_path / "m" / "models" / "model_normalized.obj"
    mesh.parent.mkdir(parents=True)
    mesh.write_text("v 0 0 0\n")
    sidecar = mesh.with_name(SIZE_SIDECAR)
    for text in ("{", "[]", '{"metric_extents": [1, 2]}', '{"metric_extents": [1, -2, 3]}',
                 '{"metric_extents": [1, "x", 3]}', '{"metric_extents": [1, NaN, 3]}', '{"other": 1}'):
        sidecar.write_text(text)
        assert read_metric_extents(mesh) is None, text
    sidecar.write_text('{"metric_extents": [0.5, 0.8, 0.4]}')
    assert read_metric_extents(mesh) == (0.5, 0.8, 0.4)
    # the catalog's (C, 3) array: NaN rows where a model has no size
    sidecar.unlink()
    both = read_metric_extents_of([*entries, type(entries[0])("x/m", "x", "m", "x", mesh)])
    assert np.array_equal(both[:3], [read_metric_extents(e.mesh_path) for e in entries]) and np.isnan(both[3]).all()
