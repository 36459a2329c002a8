"""`cadret synth predicted`: predicted-box crops cut again from an existing tiny scans folder."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from synth.scans.presets import CATEGORY_SYNSETS, PRESETS

SCENES = 4
SCAN_SEED = 11  # scenes and seed of the `tiny_seen_scans` fixture (tests/synth/conftest.py)
COPIED = ("evaluation.json", "splits.json", "full_annotations.json", "crops/train.npz", "crops/val.npz")


@pytest.fixture(scope="session")
def rp_pred(tiny_seen_scans, tmp_path_factory) -> Path:
    """The predicted-box copy of `tiny_seen_scans` (test split re-cropped, seed 5)."""
    from synth.scans.repredict import repredict_scans

    out = tmp_path_factory.mktemp("rp_pred") / "pred"
    repredict_scans(tiny_seen_scans, out, seed=5)
    return out


@pytest.fixture(scope="session")
def rp_all(tiny_seen_scans, tmp_path_factory) -> Path:
    """Every split re-cropped in predicted boxes (more objects for the error statistics)."""
    from synth.scans.repredict import repredict_scans

    out = tmp_path_factory.mktemp("rp_all") / "pred"
    repredict_scans(tiny_seen_scans, out, seed=5, splits=("train", "val", "test"))
    return out


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_two_runs_are_byte_identical_whatever_the_worker_count(tiny_seen_scans, rp_pred, tmp_path):
    from synth.scans.repredict import repredict_scans

    repredict_scans(tiny_seen_scans, tmp_path / "again", seed=5, workers=2)
    a, b = _files(rp_pred), _files(tmp_path / "again")
    assert sorted(a) == sorted(b) == sorted([*COPIED, "crops/test.npz", "manifest.json"])
    assert [k for k in a if a[k] != b[k]] == []
    # another seed: other test boxes, same training data
    repredict_scans(tiny_seen_scans, tmp_path / "other", seed=6)
    c = _files(tmp_path / "other")
    assert c["crops/test.npz"] != a["crops/test.npz"]
    assert all(c[name] == a[name] for name in COPIED)


def test_training_data_and_ground_truth_are_the_source_bytes(tiny_seen_scans, rp_pred, tmp_path):
    from cadret.digest import sha256_file
    from synth.scans.repredict import repredict_scans

    for name in COPIED:
        assert (rp_pred / name).read_bytes() == (tiny_seen_scans / name).read_bytes(), name
    assert (rp_pred / "crops/test.npz").read_bytes() != (tiny_seen_scans / "crops/test.npz").read_bytes()
    src = json.loads((tiny_seen_scans / "manifest.json").read_text())
    man = json.loads((rp_pred / "manifest.json").read_text())
    assert src["boxes"] == "gt" and man["boxes"] == "predicted"
    assert man["protocol"] == src["protocol"] and man["objects"] == src["objects"]
    pred = man["predicted"]
    assert pred["source"]["manifest_sha256"] == sha256_file(tiny_seen_scans / "manifest.json")
    assert pred["source"]["path"] == str(tiny_seen_scans.resolve())
    assert pred["seed"] == 5 and pred["splits"] == ["test"]
    assert set(pred["perturbation"]) >= {"center_abs_m", "extent_log_sigma", "heading_deg", "flip_prob"}
    for name, digest in man["files"].items():
        assert sha256_file(rp_pred / name) == digest, name
    # hard links: same bytes, same inodes, and no staging folder left next to the output
    repredict_scans(tiny_seen_scans, tmp_path / "linked", seed=5, link=True)
    assert _files(tmp_path / "linked") == _files(rp_pred) | {
        "manifest.json": (tmp_path / "linked/manifest.json").read_bytes()}
    for name in COPIED:
        assert os.stat(tmp_path / "linked" / name).st_ino == os.stat(tiny_seen_scans / name).st_ino
    assert sorted(p.name for p in tmp_path.iterdir()) == ["linked"]


def _heading_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (degrees) between the box X axes of two upright boxes, modulo a front/back flip."""
    cos = abs(float(a[:, 0] @ b[:, 0]))
    return float(np.degrees(np.arccos(min(1.0, cos))))


def test_boxes_differ_from_ground_truth_by_detector_sized_errors(tiny_seen_scans, rp_all):
    from readers.crops import read_crops

    shifts, ratios, turns = [], [], []
    for split in ("train", "val", "test"):
        src = read_crops(tiny_seen_scans / "crops" / f"{split}.npz")
        new = read_crops(rp_all / "crops" / f"{split}.npz")
        # same objects, same order: evaluation.json applies
        assert new.object_key.tolist() == src.object_key.tolist()
        assert new.category.tolist() == src.category.tolist()
        for i in range(len(src)):
            gt, box = src.box(i), new.box(i)
            shifts.append(np.linalg.norm(box.center - gt.center))
            ratios.append(box.extents / gt.extents)
            turns.append(_heading_error_deg(gt.rotation, box.rotation))
            np.testing.assert_allclose(box.rotation[:, 1], [0, 0, 1], atol=1e-9)  # still upright
            np.testing.assert_allclose(box.rotation.T @ box.rotation, np.eye(3), atol=1e-9)
    shifts, ratios, turns = np.array(shifts), np.array(ratios), np.array(turns)
    assert len(shifts) >= 10
    assert np.all(shifts > 1e-4) and 0.01 < np.median(shifts) < 0.2  # centimetres, not metres
    assert np.all((ratios > 0.6) & (ratios < 1.6)) and 0.03 < np.std(np.log(ratios)) < 0.25
    assert np.all(turns < 30) and np.median(turns) > 0.3  # a few degrees


def test_crops_are_non_empty_and_masks_consistent(tiny_seen_scans, rp_pred):
    from readers.crops import read_crops

    manifest = json.loads((rp_pred / "manifest.json").read_text())
    min_voxels = manifest["config"]["min_crop_voxels"]
    crops = read_crops(rp_pred / "crops" / "test.npz")
    occ, mask = crops.occupancy, crops.mask
    assert len(crops) > 0
    assert np.all(occ.reshape(len(crops), -1).sum(1) >= min_voxels)
    assert np.all(mask[occ])  # occupied voxels are observed
    frac = mask.reshape(len(crops), -1).mean(1)
    assert np.all((frac > 0.05) & (frac < 1.0))
    np.testing.assert_allclose(crops.scale, crops.box_extents / np.linalg.norm(crops.box_extents, axis=1,
                                                                               keepdims=True), atol=1e-6)
    stats = manifest["predicted"]["stats"]["test"]
    assert stats["objects"] == len(crops) and stats["empty_crops"] == 0
    assert 0.0 < stats["mean_mask_outside_source"] < 0.6


def test_mask_agrees_with_the_simulator_tsdf_mask(protocol_cads, tiny_seen_scans):
    """Re-simulates the scenes' TSDF and compares the derived masks with the true ones."""
    from geometry import GridSpec
    from readers.crops import read_crops
    from readers.ply import read_ply
    from readers.shapenet import read_catalog
    from synth.scans.crops import observed_mask
    from synth.scans.repredict import object_seed, predicted_crop
    from synth.scans.scene import SceneJob, simulate_scene
    from synth.scans.simulate import assign_splits, check_database, scene_seed

    spec = GridSpec(32, 2)
    db = check_database(read_catalog(protocol_cads), "seen", 3)
    splits = assign_splits(SCENES, SCAN_SEED, PRESETS["tiny"].splits)
    agree = {"nearest": [], "unobserved": []}
    for idx in (0, 1):
        job = SceneJob(f"scene{idx:04d}_00", splits[idx], scene_seed(SCAN_SEED, idx), tuple(CATEGORY_SYNSETS),
                       PRESETS["tiny"], "gt", str(tiny_seen_scans / "_tmp"),
                       {s: [(e.cad_id, str(e.mesh_path)) for e in db[s]] for s in db})
        volume = simulate_scene(job, keep_debug=True).debug["volume"]
        shutil.rmtree(tiny_seen_scans / "_tmp")
        crops = read_crops(tiny_seen_scans / "crops" / f"{splits[idx]}.npz")
        ply = read_ply(tiny_seen_scans / "scans" / job.scene_id / f"{job.scene_id}_vh_clean_2.ply")
        rows = [i for i, k in enumerate(crops.object_key) if str(k).startswith(job.scene_id + ":")]
        assert rows
        for i in rows:
            for outside in agree:
                crop, facts = predicted_crop(ply.points, ply.faces, crops.box(i), crops.mask[i], spec,
                                             object_seed(5, str(crops.object_key[i])), 20, outside)
                true = observed_mask(volume, crop.box, spec) | crop.occupancy
                agree[outside].append((crop.mask == true).mean())
    assert np.mean(agree["nearest"]) > 0.88
    assert np.mean(agree["nearest"]) > np.mean(agree["unobserved"])


def test_resample_mask_is_exact_for_the_same_box_and_a_one_voxel_shift():
    from geometry import GridSpec, OrientedBox
    from synth.scans.repredict import resample_mask

    spec = GridSpec(16, 2)
    rng = np.random.default_rng(0)
    mask = rng.random(spec.shape) < 0.5
    box = OrientedBox.from_yaw([1.0, 2.0, 0.5], [0.6, 0.9, 1.2], 0.4, up="z")
    same, outside = resample_mask(mask, box, box, spec)
    assert np.array_equal(same, mask) and outside == 0.0
    # moved by one voxel along its own +X: voxel i of the new grid is voxel i + 1 of the old one
    step = box.extents[0] / spec.inner
    moved = OrientedBox.from_matrix(box.center + box.rotation[:, 0] * step, box.extents, box.rotation)
    for mode in ("nearest", "unobserved"):
        shifted, outside = resample_mask(mask, box, moved, spec, outside=mode)
        assert np.array_equal(shifted[:-1], mask[1:])
        assert outside == pytest.approx(1 / spec.resolution)
    assert np.array_equal(resample_mask(mask, box, moved, spec, "nearest")[0][-1], mask[-1])
    assert not resample_mask(mask, box, moved, spec, "unobserved")[0][-1].any()
    with pytest.raises(ValueError, match="outside"):
        resample_mask(mask, box, moved, spec, outside="guess")
    with pytest.raises(ValueError, match="mask"):
        resample_mask(mask[:-1], box, moved, spec)


def test_evaluate_accepts_the_folder_as_predicted(protocol_cads, tiny_seen_scans, rp_pred, tmp_path):
    from evaluation.benchmark import check_inputs, load_benchmark

    checked = check_inputs(protocol_cads, rp_pred, protocol="seen", boxes="predicted")
    assert checked.boxes == "predicted"
    bench = load_benchmark(checked, voxel_cache=tmp_path / "voxels")
    src = check_inputs(protocol_cads, tiny_seen_scans, boxes="gt")
    assert bench.queries.object_key.tolist() == src.query_keys.tolist()
    assert len(bench.ground_truth) == len(bench.queries.object_key)
    with pytest.raises(ValueError, match="boxes"):
        check_inputs(protocol_cads, rp_pred, boxes="gt")


def test_command_line_writes_the_folder(tiny_seen_scans, tmp_path, capsys):
    from cadret.cli import main

    rc = main(["synth", "predicted", "--scans", str(tiny_seen_scans), "--out", str(tmp_path / "cli"),
               "--seed", "5", "--splits", "test"])
    assert rc == 0 and "synth predicted" in capsys.readouterr().out
    assert json.loads((tmp_path / "cli" / "manifest.json").read_text())["boxes"] == "predicted"


def test_bad_inputs_fail_before_any_output(tiny_seen_scans, rp_pred, tmp_path):
    from synth.scans.repredict import SourceScansError, repredict_scans

    with pytest.raises(SourceScansError, match="ground-truth"):
        repredict_scans(rp_pred, tmp_path / "twice")  # already predicted
    with pytest.raises(SourceScansError, match="manifest.json"):
        repredict_scans(tmp_path, tmp_path / "x")
    with pytest.raises(ValueError, match="splits"):
        repredict_scans(tiny_seen_scans, tmp_path / "x", splits=("test", "dev"))
    with pytest.raises(ValueError, match="mask_outside"):
        repredict_scans(tiny_seen_scans, tmp_path / "x", mask_outside="maybe")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "f").write_text("x")
    with pytest.raises(FileExistsError, match="--out"):
        repredict_scans(tiny_seen_scans, tmp_path / "full")
    # a source whose fused mesh is gone: named, and no output left behind
    broken = tmp_path / "broken"
    shutil.copytree(tiny_seen_scans, broken)
    scene = json.loads((broken / "splits.json").read_text())["test"][0]
    shutil.rmtree(broken / "scans" / scene)
    with pytest.raises(SourceScansError, match=f"{scene}_vh_clean_2.ply"):
        repredict_scans(broken, tmp_path / "out")
    assert not (tmp_path / "out").exists() and not (tmp_path / ".out.partial").exists()


def _instance_points(scene_dir: Path, object_id: int) -> np.ndarray:
    """The object's vertices, read straight from the scene's segments and aggregation files."""
    from readers.ply import read_ply

    sid = scene_dir.name
    verts = read_ply(scene_dir / f"{sid}_vh_clean_2.ply").points
    segs = np.asarray(json.loads((scene_dir / f"{sid}_vh_clean_2.0.010000.segs.json").read_text())["segIndices"])
    groups = json.loads((scene_dir / f"{sid}.aggregation.json").read_text())["segGroups"]
    own = next(g["segments"] for g in groups if int(g["objectId"]) == object_id)
    return verts[np.isin(segs, own)]


@pytest.mark.parametrize(("heading", "bottom"), [("nearest", "points"), ("canonical", "floor")])
def test_fitted_boxes_enclose_the_instance_points_at_minimal_floor_area(tiny_seen_scans, tmp_path, heading, bottom):
    from readers.crops import read_crops
    from synth.scans.repredict import TO_FLOOR, repredict_scans

    out = tmp_path / heading
    repredict_scans(tiny_seen_scans, out, splits=("train", "val", "test"), boxes="fitted", heading=heading,
                    bottom=bottom)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["predicted"]["box_source"] == "fitted" and manifest["predicted"]["fitted_heading"] == heading
    assert manifest["predicted"]["fitted_bottom"] == bottom
    checked = grounded = 0
    for split in ("train", "val", "test"):
        src = read_crops(tiny_seen_scans / "crops" / f"{split}.npz")
        new = read_crops(out / "crops" / f"{split}.npz")
        assert new.object_key.tolist() == src.object_key.tolist()
        for i, key in enumerate(src.object_key.tolist()):
            scene, oid = key.rsplit(":", 1)
            pts = _instance_points(tiny_seen_scans / "scans" / scene, int(oid))
            box, gt = new.box(i), src.box(i)
            np.testing.assert_allclose(box.rotation[:, 1], [0, 0, 1], atol=1e-9)  # upright
            local = box.world_to_box(pts)
            assert np.all(np.abs(local) <= box.extents / 2 + 1e-6)  # encloses every point
            # tight: every face of the box touches a point, but with "floor" the bottom of a box
            # whose lowest point is within TO_FLOOR of the floor, which lies on the floor (z = 0)
            low = float(pts[:, 2].min())
            on_floor = bottom == "floor" and 0 < low < TO_FLOOR
            reach = np.maximum(local.max(0), -local.min(0))
            np.testing.assert_allclose(reach, box.extents / 2, atol=1e-6)
            bottom_z = box.center[2] - box.extents[1] / 2
            assert bottom_z == pytest.approx(0.0 if on_floor else low, abs=1e-6)
            np.testing.assert_allclose(local[:, 1].max(), box.extents[1] / 2, atol=1e-6)
            grounded += on_floor
            # minimal floor area against a brute-force sweep of headings (1-degree steps)
            fl = pts[:, :2]
            areas = []
            for a in np.radians(np.arange(0.0, 90.0, 1.0)):
                u, v = fl @ [np.cos(a), np.sin(a)], fl @ [-np.sin(a), np.cos(a)]
                areas.append(np.ptp(u) * np.ptp(v))
            assert box.extents[0] * box.extents[2] <= min(areas) + 1e-9
            cos_x = float(gt.rotation[:, 0] @ box.rotation[:, 0])
            if heading == "nearest":
                assert cos_x >= np.cos(np.radians(45.0)) - 1e-9  # the quarter turn nearest the truth
            else:
                assert box.extents[0] >= box.extents[2] - 1e-9  # the fit's canonical heading
            checked += 1
    assert checked >= 10
    assert (grounded > 0) == (bottom == "floor")  # the simulator's objects stand on its floor
    stats = manifest["predicted"]["stats"]["test"]
    assert stats["no_points_gt_box_kept"] == 0 and stats["empty_crops"] == 0
    with pytest.raises(ValueError, match="boxes"):
        repredict_scans(tiny_seen_scans, tmp_path / "x", boxes="guessed")
    with pytest.raises(ValueError, match="heading"):
        repredict_scans(tiny_seen_scans, tmp_path / "x", boxes="fitted", heading="front")
    with pytest.raises(ValueError, match="bottom"):
        repredict_scans(tiny_seen_scans, tmp_path / "x", boxes="fitted", bottom="ceiling")
