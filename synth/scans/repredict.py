"""Predicted-box crops for an existing scans folder, without re-simulating its scenes.

`cadret synth scans --boxes predicted` regenerates every scene (rooms, frames, TSDF), which is
too slow to repeat for the large sets. This module derives a predicted-box scans folder from a
ground-truth-box one (`repredict_scans`):

- `crops/train.npz`, `crops/val.npz`, `evaluation.json`, `splits.json`,
  `full_annotations.json` are copied (or hard-linked) unchanged, so the trained baselines see
  the very ground-truth-box training data of the source;
- the crops of the chosen splits (default: `test`) are cut again from the saved fused scene
  meshes (`scans/<scene>/<scene>_vh_clean_2.ply`) in boxes perturbed by
  `synth.scans.detector.perturb_box`, one deterministic generator per object key, with the
  simulator's own crop function (`synth.scans.crops.object_crop`);
- or, with ``boxes="fitted"``, in the minimal-area box of each object's instance points (the
  scene's segments and aggregation, as a real ScanNet scene is read), the box a user fits to a
  point query;
- object keys and their order are those of the source file, so `evaluation.json` applies
  unchanged; the crop files are read and written with `readers.crops`.

Observed-space mask: the simulator derives it from the TSDF volume, which it does not save
(nor the camera poses). A re-cropped voxel is observed when the source crop's voxel that holds
its centre (after the box transforms new box -> world -> source box) was observed: the same
TSDF test, sampled once more by nearest neighbour. Voxels whose centre falls outside the source
grid (the predicted box reaches beyond the ground-truth padded box) take the value of the
nearest source border voxel (default; against the true TSDF mask it agrees on ~90% of those
voxels, where calling them unobserved agrees on ~55%), or are unobserved
(`mask_outside="unobserved"`). Occupied voxels are observed, as in the simulator. The share of
extrapolated voxels is recorded in the manifest (docs/SCANS.md has the figures).

Differences from a `--boxes predicted` simulation: the perturbation streams are per object
(not per scene), and every source object is kept (the simulator drops objects whose predicted
crop is nearly empty; here the keys must match the source's ground truth).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cadret.digest import sha256_file
from geometry import GridSpec, OrientedBox
from geometry.voxelize import voxel_indices
from readers.crops import ScanCrops, crop_path, read_crops, write_crops
from readers.scans_manifest import read_manifest, write_manifest
from synth.scans import detector
from synth.scans.crops import Crop
from synth.scans.output import staged_folder

METHOD = "cadret.synth.scans.repredict/1"
SPLITS = ("train", "val", "test")
# files taken unchanged from the source (plus the crop files of the splits not re-cropped)
COPIED = ("evaluation.json", "splits.json", "full_annotations.json")
MASK_OUTSIDE = ("nearest", "unobserved")
MAX_DRAWS = 8  # box draws per object before keeping the fullest crop
# where the new boxes come from: a detector's perturbation of the ground truth, or the
# minimal-area box of the object's observed points (the service's fit for a point query)
BOX_SOURCES = ("detector", "fitted")
# the heading of a fitted box: its quarter turn nearest the ground truth's (the answer of an
# ideal heading search), or the fit's own canonical one (front unknown, as a real query)
FITTED_HEADINGS = ("nearest", "canonical")
FITTED_BOTTOMS = ("floor", "points")
TO_FLOOR = 0.10  # m: a segment whose lowest point lies this near the floor stands on it


def segment_box(points: np.ndarray, bottom: str = "floor") -> OrientedBox:
    """Returns the minimal-area box of an object's segment points (N, 3) in a simulated scene
    (Z up, floor at z = 0).

    bottom "floor": a box whose lowest point lies within TO_FLOOR of the floor is extended down to
    it. A real ScanNet segment of an object standing on the floor reaches the floor (the median box
    bottom of scene0000_00 is 1.2 cm above it: `cadret synth realism`'s `bottom_above_floor`), but
    the simulator labels no vertex below 2 cm as an object's, which would leave the floor a voxel
    under every fitted box. "points": the points' box.
    """
    from readers.scannet import minimal_area_box

    if bottom not in FITTED_BOTTOMS:
        raise ValueError(f"`bottom` must be one of {FITTED_BOTTOMS}, got {bottom!r}")
    box = minimal_area_box(points, up="z")
    low, high = float(np.min(points[:, 2])), float(np.max(points[:, 2]))
    if bottom == "points" or not 0.0 < low < TO_FLOOR:
        return box
    center, extents = box.center.copy(), box.extents.copy()
    center[2], extents[1] = high / 2.0, high  # box Y is the world's up
    return OrientedBox(center, extents, box.rotation)


class SourceScansError(ValueError):
    """The source scans folder cannot be re-predicted (missing files, not ground-truth boxes)."""


def object_seed(seed: int, object_key: str) -> int:
    """Returns the 63-bit seed of one object's box perturbation and surface sampling.

    A function of (seed, object key) only: the result does not depend on the order in which
    scenes are processed nor on the number of workers.
    """
    digest = hashlib.sha256(f"{METHOD}:{int(seed)}:{object_key}".encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


def resample_mask(
    mask: np.ndarray, source_box: OrientedBox, box: OrientedBox, spec: GridSpec,
    outside: str = "nearest",
) -> tuple[np.ndarray, float]:
    """Returns the mask (R, R, R) bool of `box`'s grid read from a mask of `source_box`'s grid.

    mask: (R, R, R) bool observed space in the crop grid of `source_box` (`spec`).
    Each voxel of the new grid takes the value of the source voxel holding its centre (nearest
    neighbour). Centres outside the source grid take the nearest border voxel's value
    (`outside="nearest"`, the source grid's border extended outwards) or are unobserved
    (`outside="unobserved"`). Also returns the share of the new grid's voxels whose centre
    fell outside the source grid.
    """
    if outside not in MASK_OUTSIDE:
        raise ValueError(f"`outside` must be one of {MASK_OUTSIDE}, got {outside!r}")
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != spec.shape:
        raise ValueError(f"`mask` must have shape {spec.shape}, got {mask.shape}")
    r = spec.resolution
    centers = spec.voxel_centers(box.extents).reshape(-1, 3)  # (R^3, 3) new box frame
    local = source_box.world_to_box(box.box_to_world(centers))  # (R^3, 3) source box frame
    coords = spec.to_continuous(local, source_box.extents)  # (R^3, 3) source voxel coordinates
    flat, keep = voxel_indices(coords, resolution=r)
    values = mask.reshape(-1)
    if outside == "nearest":
        idx = np.clip(np.floor(coords), 0, r - 1).astype(np.int64)  # (R^3, 3)
        out = values[(idx[:, 0] * r + idx[:, 1]) * r + idx[:, 2]]
    else:
        out = np.zeros(mask.size, bool)
        out[np.flatnonzero(keep)] = values[flat]
    return out.reshape(spec.shape), float(1.0 - keep.mean())


def predicted_crop(
    vertices: np.ndarray, faces: np.ndarray, gt_box: OrientedBox, source_mask: np.ndarray,
    spec: GridSpec, seed: int, min_voxels: int = 0, outside: str = "nearest",
) -> tuple[Crop, dict]:
    """Returns the crop of a fused mesh in a perturbed copy of `gt_box`, and facts about it.

    vertices (V, 3), faces (F, 3): the fused scene mesh (world); source_mask (R, R, R) bool:
    the observed space of the `gt_box` crop. Boxes are drawn from one generator seeded `seed`
    until the crop holds >= `min_voxels` occupied voxels (at most `MAX_DRAWS` draws, then the
    fullest draw): a detector only reports boxes around points it saw.
    Facts: "draws", "voxels" (occupied), "outside" (see `resample_mask`).
    """
    from synth.scans.crops import object_crop

    rng = np.random.default_rng(seed)
    best = None
    for draw in range(1, MAX_DRAWS + 1):
        box = detector.perturb_box(gt_box, rng)
        crop = object_crop(vertices, faces, None, box, spec, seed=seed % (2**31))
        voxels = int(crop.occupancy.sum())
        if best is None or voxels > best[1]:
            best = (crop, voxels, draw)
        if voxels >= min_voxels:
            break
    crop, voxels, _ = best
    mask, share = resample_mask(source_mask, gt_box, crop.box, spec, outside)
    crop.mask = mask | crop.occupancy  # occupied voxels are observed, as in the simulator
    return crop, {"draws": draw, "voxels": voxels, "outside": share}


def nearest_turn(box: OrientedBox, reference: OrientedBox) -> OrientedBox:
    """Returns the quarter turn of `box` about its +Y whose axes are nearest `reference`'s."""
    turns = [box.turned(k) for k in range(4)]
    return max(turns, key=lambda b: float(np.trace(reference.rotation.T @ b.rotation)))


def fitted_crop(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray | None, gt_box: OrientedBox,
    source_mask: np.ndarray, spec: GridSpec, seed: int, heading: str = "canonical",
    outside: str = "nearest", bottom: str = "floor",
) -> tuple[Crop, dict]:
    """Returns the crop of a fused mesh in the minimal-area box of the object's points.

    points (N, 3): the object's observed vertices (its instance segment), or None when it has
    none, where the ground-truth box is kept (facts "fallback" 1). heading: see FITTED_HEADINGS;
    bottom: see `segment_box`.
    """
    from synth.scans.crops import object_crop

    if heading not in FITTED_HEADINGS:
        raise ValueError(f"`heading` must be one of {FITTED_HEADINGS}, got {heading!r}")
    fallback = points is None or len(points) == 0
    box = gt_box if fallback else segment_box(points, bottom)
    if not fallback and heading == "nearest":
        box = nearest_turn(box, gt_box)
    crop = object_crop(vertices, faces, None, box, spec, seed=seed % (2**31))
    mask, share = resample_mask(source_mask, gt_box, crop.box, spec, outside)
    crop.mask = mask | crop.occupancy
    return crop, {"draws": 1, "voxels": int(crop.occupancy.sum()), "outside": share,
                  "fallback": int(fallback)}


@dataclass
class _SceneJob:
    """One scene's objects to re-crop (picklable)."""

    ply: str
    rows: list[int]
    keys: list[str]
    centers: np.ndarray  # (n, 3)
    extents: np.ndarray  # (n, 3)
    rotations: np.ndarray  # (n, 3, 3)
    masks: np.ndarray  # (n, R, R, R) bool source masks
    resolution: int
    padding: int
    seed: int
    min_voxels: int
    outside: str
    boxes: str = "detector"
    heading: str = "canonical"
    bottom: str = "floor"


def _recrop_scene(job: _SceneJob) -> list[dict]:
    """Returns one record per object of the scene: packed grids, scale, predicted box, facts."""
    from readers.ply import read_ply
    from readers.scannet import read_scene

    spec = GridSpec(job.resolution, job.padding)
    instances = {}
    if job.boxes == "fitted":
        scene = read_scene(Path(job.ply).parent)
        vertices, faces = scene.vertices, scene.faces
        instances = {inst.object_id: inst.points for inst in scene.instances}
    else:
        ply = read_ply(job.ply)
        vertices, faces = ply.points, ply.faces  # (V, 3), (F, 3)
    out = []
    for i, key in enumerate(job.keys):
        gt = OrientedBox(job.centers[i], job.extents[i], job.rotations[i])
        if job.boxes == "fitted":
            points = instances.get(int(key.rsplit(":", 1)[1]))
            crop, facts = fitted_crop(vertices, faces, points, gt, job.masks[i], spec,
                                      object_seed(job.seed, key), job.heading, job.outside, job.bottom)
        else:
            crop, facts = predicted_crop(vertices, faces, gt, job.masks[i], spec,
                                         object_seed(job.seed, key), job.min_voxels, job.outside)
        out.append({"row": job.rows[i], "box": crop.box, "scale": crop.scale,
                    "occupancy": crop.occupancy, "mask": crop.mask, **facts})
    return out


def _read_source(scans: Path) -> dict:
    """Returns the source manifest after checking the folder can be re-predicted."""
    if not scans.is_dir():
        raise SourceScansError(f"`--scans`: no such folder: {scans}")
    path = scans / "manifest.json"
    if not path.is_file():
        raise SourceScansError(f"`--scans`: {path} missing (not a complete `synth scans` output)")
    manifest = read_manifest(path)
    if manifest.get("boxes", "gt") != "gt":
        raise SourceScansError(
            f"`--scans`: {path} has boxes {manifest.get('boxes')!r}; the source must have "
            f"ground-truth boxes (perturbing predicted boxes would compound the errors)")
    for name in (*COPIED, *[f"crops/{s}.npz" for s in SPLITS]):
        if not (scans / name).is_file():
            raise SourceScansError(f"`--scans`: {scans / name} missing")
    return manifest


def _place(src: Path, dst: Path, link: bool) -> None:
    """Copies `src` to `dst` (hard link when `link` and the file system allows it)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if link:
        try:
            os.link(src, dst)
            return
        except OSError:
            pass  # another device or no hard links there: copy
    shutil.copyfile(src, dst)


def repredict_scans(
    scans: str | os.PathLike,
    out: str | os.PathLike,
    seed: int = 0,
    splits: tuple[str, ...] | list[str] = ("test",),
    link: bool = False,
    workers: int = 1,
    mask_outside: str = "nearest",
    progress: bool = False,
    boxes: str = "detector",
    heading: str = "canonical",
    bottom: str = "floor",
) -> dict:
    """Writes a predicted-box copy of the scans folder `scans` into `out`; returns its manifest.

    seed: seed of the box perturbations (per object key, see `object_seed`).
    splits: the splits whose crops are cut again in predicted boxes; the others are copied.
    link: hard-link the unchanged files instead of copying them (same bytes either way; the
        source is never written to, and its writers replace files rather than edit them).
    mask_outside: how mask voxels beyond the source crop grid are set (`resample_mask`).
    boxes: "detector" (perturbed ground truth) or "fitted" (minimal-area box of the object's
        instance points, read from the scene's segments and aggregation); heading: the fitted
        box's heading (FITTED_HEADINGS); bottom: where its bottom lies (`segment_box`).
    """
    splits = tuple(splits)
    if not splits or len(set(splits)) != len(splits) or not set(splits) <= set(SPLITS):
        raise ValueError(f"`splits` must be distinct names among {SPLITS}, got {list(splits)}")
    if workers < 1:
        raise ValueError(f"`workers` must be >= 1, got {workers}")
    if mask_outside not in MASK_OUTSIDE:
        raise ValueError(f"`mask_outside` must be one of {MASK_OUTSIDE}, got {mask_outside!r}")
    if boxes not in BOX_SOURCES:
        raise ValueError(f"`boxes` must be one of {BOX_SOURCES}, got {boxes!r}")
    if heading not in FITTED_HEADINGS:
        raise ValueError(f"`heading` must be one of {FITTED_HEADINGS}, got {heading!r}")
    if bottom not in FITTED_BOTTOMS:
        raise ValueError(f"`bottom` must be one of {FITTED_BOTTOMS}, got {bottom!r}")
    src_dir, out_dir = Path(scans), Path(out)
    source = _read_source(src_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        raise FileExistsError(f"`--out`: {out_dir} exists and is not empty")
    if out_dir.resolve() == src_dir.resolve():
        raise ValueError("`--out` must differ from `--scans`")

    t0 = time.perf_counter()
    # the manifest is written last inside the staging folder; the rename publishes it whole
    with staged_folder(out_dir, "crops") as staging:
        manifest = _repredict_into(src_dir, staging, source, int(seed), splits, link, workers,
                                   mask_outside, progress, boxes, heading, bottom)
    manifest["_timing_s"] = {"total": round(time.perf_counter() - t0, 3)}
    return manifest


def _repredict_into(src_dir: Path, staging: Path, source: dict, seed: int, splits: tuple[str, ...],
                    link: bool, workers: int, mask_outside: str, progress: bool,
                    boxes: str = "detector", heading: str = "canonical", bottom: str = "floor") -> dict:
    from synth.scans.simulate import _pool_map

    config = source.get("config", {})
    padding = int(config.get("padding", 2))
    min_voxels = int(config.get("min_crop_voxels", 20))
    for name in COPIED:
        _place(src_dir / name, staging / name, link)
    stats = {}
    for split in SPLITS:
        src_crops = crop_path(src_dir, split)
        if split not in splits:
            _place(src_crops, crop_path(staging, split), link)
            continue
        source_crops = read_crops(src_crops)
        keys = source_crops.object_key
        by_scene: dict[str, list[int]] = {}
        for row, key in enumerate(keys):
            by_scene.setdefault(key.rsplit(":", 1)[0], []).append(row)
        jobs = []
        for scene, rows in by_scene.items():
            ply = src_dir / "scans" / scene / f"{scene}_vh_clean_2.ply"
            if not ply.is_file():
                raise SourceScansError(f"`--scans`: fused mesh {ply} missing (needed by {split} crops)")
            r = np.asarray(rows)
            jobs.append(_SceneJob(str(ply), rows, [str(keys[i]) for i in rows],
                                  source_crops.box_center[r], source_crops.box_extents[r],
                                  source_crops.box_rotation[r], source_crops.mask[r],
                                  source_crops.resolution, padding, seed, min_voxels, mask_outside,
                                  boxes, heading, bottom))
        records = [rec for recs in _pool_map(_recrop_scene, jobs, workers, f"{split} scenes", progress)
                   for rec in recs]
        records.sort(key=lambda rec: rec["row"])  # the source's order
        n = len(keys)
        recropped = source_crops if not n else ScanCrops.from_boxes(
            occupancy=np.stack([rec["occupancy"] for rec in records]),
            mask=np.stack([rec["mask"] for rec in records]),
            scale=np.stack([rec["scale"] for rec in records]),
            boxes=[rec["box"] for rec in records],
            category=source_crops.category, object_key=keys)  # the source's keys, in its order
        write_crops(crop_path(staging, split), recropped)
        outside = [rec["outside"] for rec in records]
        stats[split] = {
            "objects": n,
            "empty_crops": sum(1 for rec in records if rec["voxels"] == 0),
            "below_min_voxels": sum(1 for rec in records if rec["voxels"] < min_voxels),
            "redrawn": sum(1 for rec in records if rec["draws"] > 1),
            "mean_mask_outside_source": round(float(np.mean(outside)), 6) if n else 0.0,
        }
        if boxes == "fitted":
            stats[split]["no_points_gt_box_kept"] = sum(rec.get("fallback", 0) for rec in records)

    files = {name: sha256_file(staging / name) for name in [*COPIED, *[f"crops/{s}.npz" for s in SPLITS]]}
    manifest = {k: v for k, v in source.items() if k not in ("files", "boxes")}
    manifest.update({
        "boxes": "predicted",
        "files": files,
        "predicted": {
            "method": METHOD,
            "seed": seed,
            "splits": list(splits),
            "box_source": boxes,
            **({"fitted_heading": heading, "fitted_bottom": bottom} if boxes == "fitted" else {}),
            "source": {"path": str(src_dir.resolve()),
                       "manifest_sha256": sha256_file(src_dir / "manifest.json"),
                       "seed": source.get("seed")},
            **({"perturbation": {"center_abs_m": detector.CENTER_ABS, "center_rel": detector.CENTER_REL,
                                 "extent_log_sigma": detector.EXTENT_LOG,
                                 "heading_deg": detector.HEADING_DEG, "flip_prob": detector.FLIP_PROB}}
               if boxes == "detector" else {}),
            "mask": {"method": "source crop mask resampled (nearest voxel) into the predicted box; "
                               "occupied voxels observed", "outside": mask_outside},
            "min_crop_voxels": min_voxels, "max_draws": MAX_DRAWS,
            "stats": stats,
        },
    })
    write_manifest(staging / "manifest.json", manifest)  # last: the folder is complete
    return manifest
