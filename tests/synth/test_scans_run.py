"""End-to-end tiny runs of `synth scans`: determinism, readers, ground truth, protocols, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from synth.scans.presets import CATEGORY_SYNSETS, PRESETS, UNSEEN_TEST, UNSEEN_TRAIN

SCENES = 4


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_two_runs_are_byte_identical_whatever_the_worker_count(protocol_cads, tiny_seen_scans, tmp_path):
    from synth.scans.simulate import run_scans

    run_scans(protocol_cads, tmp_path / "again", scenes=SCENES, seed=11, protocol="seen", preset="tiny", workers=2)
    a, b = _files(tiny_seen_scans), _files(tmp_path / "again")
    assert sorted(a) == sorted(b)
    assert [k for k in a if a[k] != b[k]] == []
    # a different seed gives different scans
    run_scans(protocol_cads, tmp_path / "other", scenes=SCENES, seed=12, protocol="seen", preset="tiny")
    c = _files(tmp_path / "other")
    assert a["full_annotations.json"] != c["full_annotations.json"]


def test_readers_read_the_output(tiny_seen_scans):
    from readers.crops import read_crops
    from readers.scan2cad import read_annotations
    from readers.scannet import read_scene

    manifest = json.loads((tiny_seen_scans / "manifest.json").read_text())
    splits = json.loads((tiny_seen_scans / "splits.json").read_text())
    assert splits["protocol"] == "seen" and all(splits[s] for s in ("train", "val", "test"))
    scenes = read_annotations(tiny_seen_scans / "full_annotations.json")
    assert [s.id_scan for s in scenes] == sorted(splits["train"] + splits["val"] + splits["test"])
    evaluation = json.loads((tiny_seen_scans / "evaluation.json").read_text())["objects"]
    total = 0
    for s in scenes:
        scan = read_scene(tiny_seen_scans / "scans" / s.id_scan)
        assert len(scan.vertices) > 1000 and len(scan.faces) > 1000
        # Z up: the floor is the lowest surface, at about z = 0
        assert abs(np.percentile(scan.vertices[:, 2], 1)) < 0.1
        labels = {i.label for i in scan.instances}
        assert {"floor", "wall"} <= labels
        for obj in s.objects:
            key = f"{s.id_scan}:{obj.index}"
            assert evaluation[key]["ground_truth"][0]["cad_id"] == obj.cad_id
            # the annotated box holds most of the object's reconstructed vertices
            inst = [i for i in scan.instances if i.object_id == obj.index]
            if inst and len(inst[0].points) > 50:
                assert obj.box.contains(inst[0].points, margin=0.06).mean() > 0.9
        total += len(s.objects)
    crops = {sp: read_crops(tiny_seen_scans / "crops" / f"{sp}.npz") for sp in ("train", "val", "test")}
    assert sum(len(c) for c in crops.values()) == total
    assert {k: len(c) for k, c in crops.items()} == manifest["objects"]


def test_crops_are_non_empty_and_carry_no_associations(tiny_seen_scans, protocol_cads):
    from readers.crops import FIELDS, encode_crops, read_crops

    cad_ids = {p.parent.parent.name for p in protocol_cads.rglob("model_normalized.obj")}
    for split in ("train", "val", "test"):
        path = tiny_seen_scans / "crops" / f"{split}.npz"
        with np.load(path) as data:
            assert sorted(data.files) == sorted(FIELDS)  # nothing else: no CAD ids
            for name in data.files:
                if data[name].dtype.kind == "U":
                    assert not any(cid in str(v) for v in data[name].ravel() for cid in cad_ids)
        crops = read_crops(path)
        assert encode_crops(crops) == path.read_bytes()  # written by the readers.crops writer
        occ, mask = crops.occupancy, crops.mask
        assert np.all(occ.reshape(len(crops), -1).sum(1) > 20)
        assert np.all(mask[occ])  # occupied voxels are observed
        frac = mask.reshape(len(crops), -1).mean(1)
        assert np.all(frac < 1.0)  # partial observation, as in real scans
        assert np.median(frac) > 0.1  # ... but mostly well observed around the object
        np.testing.assert_allclose(np.linalg.norm(crops.scale, axis=1), 1.0, atol=1e-5)


def test_ground_truth_cad_has_the_highest_similarity(tiny_seen_scans, protocol_cads):
    """Re-simulates one scene and checks the ranking against every database model."""
    from geometry import load_mesh, voxelize_mesh
    from readers.shapenet import read_catalog
    from synth.scans.annotate import similarity_matrix
    from synth.scans.scene import SceneJob, simulate_scene
    from synth.scans.simulate import assign_splits, check_database, scene_seed

    evaluation = json.loads((tiny_seen_scans / "evaluation.json").read_text())["objects"]
    for entry in evaluation.values():
        sims = [g["similarity"] for g in entry["ground_truth"]]
        assert len(sims) == 3 and sims == sorted(sims, reverse=True)
    db = check_database(read_catalog(protocol_cads), "seen", 3)
    idx = 1
    split = assign_splits(SCENES, 11, PRESETS["tiny"].splits)[idx]
    job = SceneJob(f"scene{idx:04d}_00", split, scene_seed(11, idx), tuple(CATEGORY_SYNSETS),
                   PRESETS["tiny"], "gt", str(tiny_seen_scans / "_tmp"),
                   {s: [(e.cad_id, str(e.mesh_path)) for e in db[s]] for s in db})
    res = simulate_scene(job, keep_debug=True)
    for obj in res.debug["room"].objects:
        clean = voxelize_mesh(obj.mesh_local)
        entries = db[obj.synset]
        grids = [voxelize_mesh(load_mesh(e.mesh_path)) for e in entries]
        sim = similarity_matrix(clean.occupancy.reshape(1, -1), clean.scale[None],
                                np.stack([g.occupancy.reshape(-1) for g in grids]),
                                np.stack([g.scale for g in grids]))[0]
        best = entries[int(np.argmax(sim))].cad_id
        gt = evaluation[f"{job.scene_id}:{obj.index}"]["ground_truth"]
        assert gt[0]["cad_id"] == best
        assert gt[0]["similarity"] == pytest.approx(float(sim.max()), abs=1e-5)
        if obj.source.startswith("altered:"):
            assert obj.source.split(":", 1)[1] in [g["cad_id"] for g in gt]


def test_unseen_protocol_splits_are_disjoint_in_categories(protocol_cads, tmp_path):
    from readers.crops import read_crops
    from synth.scans.simulate import run_scans

    out = tmp_path / "unseen"
    run_scans(protocol_cads, out, scenes=SCENES, seed=5, protocol="unseen", preset="tiny")
    cats = {sp: set(read_crops(out / "crops" / f"{sp}.npz").category.tolist()) for sp in ("train", "val", "test")}
    train_syn = {CATEGORY_SYNSETS[c] for c in UNSEEN_TRAIN}
    test_syn = {CATEGORY_SYNSETS[c] for c in UNSEEN_TEST}
    assert cats["train"] and cats["test"]
    assert cats["train"] | cats["val"] <= train_syn
    assert cats["test"] <= test_syn
    assert not (cats["train"] | cats["val"]) & cats["test"]


def test_predicted_boxes_differ_from_ground_truth_by_detector_sized_errors(protocol_cads, tmp_path):
    from readers.crops import read_crops
    from readers.scan2cad import read_annotations
    from synth.scans.simulate import run_scans

    out = tmp_path / "pred"
    manifest = run_scans(protocol_cads, out, scenes=SCENES, seed=11, protocol="seen", boxes="predicted", preset="tiny")
    assert manifest["boxes"] == "predicted"
    gt = {f"{s.id_scan}:{o.index}": o.box for s in read_annotations(out / "full_annotations.json") for o in s.objects}
    shifts, ratios = [], []
    for sp in ("train", "val", "test"):
        c = read_crops(out / "crops" / f"{sp}.npz")
        for i, key in enumerate(c.object_key):
            shifts.append(np.linalg.norm(c.box_center[i] - gt[str(key)].center))
            ratios.append(c.box_extents[i] / gt[str(key)].extents)
    shifts, ratios = np.array(shifts), np.array(ratios)
    assert np.all(shifts > 0) and np.median(shifts) < 0.2
    assert np.all((ratios > 0.6) & (ratios < 1.6)) and not np.allclose(ratios, 1.0)


def test_sources_are_what_gets_scanned(protocol_cads, tmp_path):
    """`sources`: scenes hold only the source folder's categories, every object one of its models altered."""
    from readers.ground_truth import read_ground_truth
    from synth.scans.simulate import run_scans

    src = tmp_path / "src"
    chosen = {}
    for name, n in (("chair", 2), ("table", 1)):
        synset = CATEGORY_SYNSETS[name]
        (src / synset).mkdir(parents=True)
        for model in sorted((protocol_cads / synset).iterdir())[:n]:
            (src / synset / model.name).symlink_to(model, target_is_directory=True)
            chosen[f"{synset}/{model.name}"] = synset
    out = tmp_path / "scanned"
    manifest = run_scans(protocol_cads, out, scenes=SCENES, seed=2, preset="tiny", sources=src)
    assert manifest["sources"] == {"chair": 2, "table": 1}
    objects = read_ground_truth(out / "evaluation.json")
    assert len(objects) == sum(manifest["objects"].values()) > 0
    for key, obj in objects.items():
        source = obj.source.removeprefix("altered:")
        assert source in chosen, (key, obj.source)
        assert obj.category == chosen[source]
        # an altered model stays closest to its own CAD (the ground truth is ranked independently)
        assert source in obj.cad_ids, key
    with pytest.raises(ValueError, match="sources"):
        run_scans(protocol_cads, tmp_path / "o5", scenes=SCENES, preset="tiny",
                  protocol="unseen", sources=src)  # chairs and tables: no unseen-test category
    with pytest.raises(FileNotFoundError, match="sources"):
        run_scans(protocol_cads, tmp_path / "o6", scenes=SCENES, preset="tiny", sources=tmp_path / "none")


def test_bad_cad_folders_fail_before_any_work(protocol_cads, tmp_path):
    import shutil

    from synth.scans.simulate import CadDatabaseError, run_scans

    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(CadDatabaseError, match="no models"):
        run_scans(empty, tmp_path / "o1", scenes=3, preset="tiny")
    assert not (tmp_path / "o1").exists() and not (tmp_path / ".o1.partial").exists()
    # a database that lacks enough lamps
    short = tmp_path / "short"
    shutil.copytree(protocol_cads, short)
    lamps = sorted((short / CATEGORY_SYNSETS["lamp"]).iterdir())
    for d in lamps[1:]:
        shutil.rmtree(d)
    with pytest.raises(CadDatabaseError, match="lamp"):
        run_scans(short, tmp_path / "o2", scenes=3, preset="tiny")
    assert not (tmp_path / "o2").exists()
    # the seen-only categories are enough for nothing less: unseen also needs lamps
    with pytest.raises(CadDatabaseError, match="lamp"):
        run_scans(short, tmp_path / "o3", scenes=3, protocol="unseen", preset="tiny")
    with pytest.raises(ValueError, match="scenes"):
        run_scans(protocol_cads, tmp_path / "o4", scenes=2, preset="tiny")


def test_interrupted_run_leaves_no_manifest(protocol_cads, tmp_path, monkeypatch):
    import synth.scans.simulate as sim

    calls = {"n": 0}
    real = sim._run_scene

    def crash_on_second(job):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(job)

    monkeypatch.setattr(sim, "_run_scene", crash_on_second)
    with pytest.raises(KeyboardInterrupt):
        sim.run_scans(protocol_cads, tmp_path / "out", scenes=3, preset="tiny")
    assert not (tmp_path / "out").exists()
    assert not list(tmp_path.rglob("manifest.json"))


def test_command_line(protocol_cads, tmp_path):
    import argparse

    from synth.scans.commands import register_scans

    parser = argparse.ArgumentParser()
    register_scans(parser.add_subparsers())
    args = parser.parse_args(["scans", "--cads", str(protocol_cads), "--out", str(tmp_path / "cli"),
                              "--scenes", "3", "--seed", "2", "--preset", "tiny"])
    assert args.func(args) == 0
    assert (tmp_path / "cli" / "manifest.json").is_file()
    with pytest.raises(FileExistsError):
        args.func(args)  # a finished output is never overwritten


def test_the_command_lines_offer_exactly_the_simulators_presets_and_fitted_bottoms():
    from synth.scans.commands import FITTED_BOTTOMS, PRESET_NAMES
    from synth.scans.presets import PRESETS
    from synth.scans.repredict import FITTED_BOTTOMS as BOTTOMS

    assert sorted(PRESET_NAMES) == sorted(PRESETS)
    assert FITTED_BOTTOMS == BOTTOMS
