"""Scan2CAD annotations: box formula, write -> read, object crops of scene0000_00.

There is no real full_annotations.json among the samples; the annotation here is written by
``write_annotations`` from the instance boxes of scene0000_00 with a Z-up -> Y-up scene
transform, as Scan2CAD's world is Y-up.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from geometry import GridSpec, OrientedBox, voxelize_crop
from geometry.grid import iou
from readers.scan2cad import (
    annotation_for_box,
    object_crops,
    read_annotations,
    trs_matrix,
    write_annotations,
)
from readers.scannet import read_scene

# rotation -90 degrees about X (w, x, y, z): takes the scan's +Z up to the world's +Y up
Z_TO_Y = [np.sqrt(0.5), -np.sqrt(0.5), 0.0, 0.0]
CATS = {"chair": "03001627", "stool": "03001627", "table": "04379243", "couch": "04256520",
        "bed": "02818832", "trashcan": "02747177", "cabinet": "02933112", "bookshelf": "02871439"}


@pytest.fixture(scope="module")
def scene(scene_dir):
    return read_scene(scene_dir)


@pytest.fixture(scope="module")
def annotation_file(scene, tmp_path_factory):
    scene_trs = {"translation": [0.5, -0.2, 1.0], "rotation": Z_TO_Y, "scale": [1.0, 1.0, 1.0]}
    m = trs_matrix(scene_trs)
    models, chosen = [], []
    for inst in scene.instances:
        if inst.label not in CATS:
            continue
        world_box = OrientedBox(m[:3, :3] @ inst.box.center + m[:3, 3], inst.box.extents, m[:3, :3] @ inst.box.rotation)
        # a normalised CAD: box diagonal 1, centred slightly off the origin
        cad_ext = inst.box.extents / np.linalg.norm(inst.box.extents)
        models.append(annotation_for_box(world_box, CATS[inst.label], f"cad{inst.object_id:03d}", [0.01, -0.02, 0.03], cad_ext))
        chosen.append(inst)
    path = tmp_path_factory.mktemp("s2c") / "full_annotations.json"
    write_annotations(path, [{"id_scan": "scene0000_00", "trs": scene_trs, "aligned_models": models}])
    return path, chosen


def test_read_back_boxes(annotation_file):
    path, chosen = annotation_file
    scenes = read_annotations(path)
    assert len(scenes) == 1 and scenes[0].id_scan == "scene0000_00"
    objs = scenes[0].objects
    assert len(objs) == len(chosen) >= 15
    m = scenes[0].scan_to_world()
    for obj, inst in zip(objs, chosen, strict=True):
        # the world box's corners are the scan box's corners moved by the scene transform
        expected = inst.box.corners() @ m[:3, :3].T + m[:3, 3]
        np.testing.assert_allclose(obj.box.corners(), expected, atol=1e-9)
        np.testing.assert_allclose(obj.box.rotation[:, 1], [0, 1, 0], atol=1e-9)  # world Y-up
        assert obj.cad_id == f"{obj.catid_cad}/{obj.id_cad}"


def test_object_crops_match_scan_crops(annotation_file, scene):
    path, chosen = annotation_file
    spec = GridSpec()
    crops = object_crops(read_annotations(path)[0], scene.vertices, spec)
    for crop, inst in zip(crops, chosen, strict=True):
        assert not crop.grid.is_empty
        half = crop.object.box.extents / 2 + spec.margin(crop.object.box.extents)
        assert np.all(np.abs(crop.points) <= half + 1e-9)
        direct = voxelize_crop(scene.vertices, inst.box, spec)
        assert iou(crop.grid.occupancy, direct.occupancy) > 0.99


def test_write_is_reproducible_and_round_trips(annotation_file, tmp_path):
    path, _ = annotation_file
    scenes = read_annotations(path)
    again = tmp_path / "again.json"
    write_annotations(again, scenes)
    assert again.read_bytes() == path.read_bytes()


def test_bad_annotations(tmp_path):
    good = {"catid_cad": "03001627", "id_cad": "x", "sym": "__SYM_NONE",
            "trs": {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0], "scale": [1, 1, 1]},
            "bbox": [0.5, 0.5, 0.5], "center": [0, 0, 0]}
    cases = {
        "bbox": {**good, "bbox": [0.5, 0.0, 0.5]},
        "sym": {**good, "sym": "__SYM_WEIRD"},
        "rotation": {**good, "trs": {**good["trs"], "rotation": [0, 0, 0, 0]}},
        "id_cad": {k: v for k, v in good.items() if k != "id_cad"},
    }
    for field, model in cases.items():
        path = tmp_path / f"{field}.json"
        path.write_text(json.dumps([{"id_scan": "s", "trs": good["trs"], "aligned_models": [model]}]))
        with pytest.raises(ValueError, match=field):
            read_annotations(path)
    bad = tmp_path / "notjson.json"
    bad.write_text("{")
    with pytest.raises(ValueError, match="notjson.json"):
        read_annotations(bad)
