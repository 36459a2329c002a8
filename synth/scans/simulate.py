"""The scan-simulation driver: validate, voxelise the database, simulate scenes in parallel,
rank ground truth, write the Scan2CAD / ScanNet / crop files, manifest last.

Output (`out`):
    scans/<scene>/<scene>_vh_clean_2.ply, <scene>.txt, <scene>.aggregation.json,
        <scene>_vh_clean_2.0.010000.segs.json          ScanNet layout (Z up)
    full_annotations.json                               Scan2CAD format, ground-truth CAD per object
    evaluation.json                                     per object key: ranked top-3 CADs
    crops/<split>.npz                                   docs/ARCHITECTURE.md crop format, no CAD ids
    splits.json, manifest.json                          manifest written last

Everything is written into `<out parent>/.<out name>.partial` and renamed onto `out` at the
end, so an interrupted run never leaves a folder with a manifest.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from cadret.digest import sha256_file
from cadret.pool import worker_pool
from readers.crops import ScanCrops, write_crops
from readers.ground_truth import GroundTruthEntry, write_ground_truth
from readers.scan2cad import write_annotations
from readers.scans_manifest import write_manifest
from readers.splits import Splits, splits_path, write_splits
from synth.scans.annotate import SCALE_TAU, TOP_K, rank_ground_truth, similarity_matrix
from synth.scans.output import staged_folder
from synth.scans.presets import (
    CATEGORY_SYNSETS,
    DEFAULT_SCENES,
    PRESETS,
    ScanConfig,
    protocol_categories,
)
from synth.scans.scene import SYNSET_NAMES, SceneJob, SceneResult, simulate_scene

FORMAT_VERSION = 1
SYM_NONE = "__SYM_NONE"


class CadDatabaseError(ValueError):
    """The CAD folder cannot serve the requested protocol (empty, or too few models)."""


def scene_seed(seed: int, index: int) -> int:
    """Returns the deterministic 63-bit seed of scene `index` of a run seeded `seed`."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(2, np.uint64)[0] >> 1)


def assign_splits(num_scenes: int, seed: int, shares: tuple[float, float, float]) -> list[str]:
    """Returns the split name of every scene: a seeded shuffle cut by `shares` (train, val, test).

    Every split gets at least one scene when num_scenes >= 3.
    """
    n_val = max(1, int(round(shares[1] * num_scenes))) if num_scenes >= 3 else 0
    n_test = max(1, int(round(shares[2] * num_scenes))) if num_scenes >= 3 else 0
    n_train = num_scenes - n_val - n_test
    names = ["train"] * n_train + ["val"] * n_val + ["test"] * n_test
    order = np.random.default_rng([int(seed), 7]).permutation(num_scenes)
    out = [""] * num_scenes
    for pos, scene in enumerate(order):
        out[scene] = names[pos]
    return out


def check_database(entries: list, protocol: str, min_models: int) -> dict[str, list]:
    """Returns synset -> catalog entries needed by `protocol`; raises CadDatabaseError if short."""
    if not entries:
        raise CadDatabaseError("`--cads`: the CAD folder holds no models (ShapeNet v1/v2 layout expected)")
    by_synset: dict[str, list] = {}
    for e in entries:
        by_synset.setdefault(e.synset, []).append(e)
    needed = sorted(set(protocol_categories(protocol, "train")) | set(protocol_categories(protocol, "test")))
    short = [f"{name} ({CATEGORY_SYNSETS[name]}): {len(by_synset.get(CATEGORY_SYNSETS[name], []))}"
             for name in needed if len(by_synset.get(CATEGORY_SYNSETS[name], [])) < min_models]
    if short:
        raise CadDatabaseError(
            f"`--cads`: the {protocol} protocol needs >= {min_models} models per category; "
            f"too few for: {', '.join(short)}")
    return {CATEGORY_SYNSETS[n]: sorted(by_synset[CATEGORY_SYNSETS[n]], key=lambda e: e.cad_id)
            for n in needed}


def _voxelize_cad(args: tuple[str, str, int, int]) -> dict:
    from geometry import GridSpec, load_mesh, mesh_box, voxelize_mesh

    cad_id, path, res, pad = args
    mesh = load_mesh(path)
    box = mesh_box(mesh)
    grid = voxelize_mesh(mesh, GridSpec(res, pad), solid=True, box=box)
    return {"cad_id": cad_id, "occ": np.packbits(grid.occupancy.reshape(-1)), "scale": grid.scale,
            "extents": box.extents.copy(), "center": box.center.copy()}


def _run_scene(job: SceneJob) -> SceneResult:
    return simulate_scene(job)


def _pool_map(fn: Callable, items: list, workers: int, label: str, progress: bool):
    """Yields fn(item) in order, on `workers` processes (1 = in this process)."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(items), desc=label, unit="it", leave=False)
    try:
        if workers <= 1:
            for it in items:
                yield fn(it)
                if bar:
                    bar.update()
        else:
            with worker_pool(workers) as pool:
                for res in pool.imap(fn, items, chunksize=1):
                    yield res
                    if bar:
                        bar.update()
    finally:
        if bar:
            bar.close()


def _trs_for(box_center, box_extents, box_rotation, cad_center, cad_extents) -> dict:
    """Returns the Scan2CAD `trs` that takes the normalised CAD into the object's world box."""
    from geometry.box import matrix_to_quaternion

    scale = np.asarray(box_extents) / np.asarray(cad_extents)
    rot = np.asarray(box_rotation)
    t = np.asarray(box_center) - rot @ (scale * np.asarray(cad_center))
    q = matrix_to_quaternion(rot)
    return {"translation": [round(float(x), 6) for x in t],
            "rotation": [round(float(x), 8) for x in q],
            "scale": [round(float(x), 6) for x in scale]}


def run_scans(
    cads: str | os.PathLike,
    out: str | os.PathLike,
    scenes: int | None = None,
    seed: int = 0,
    protocol: str = "seen",
    boxes: str = "gt",
    preset: str = "default",
    workers: int = 1,
    config: ScanConfig | None = None,
    progress: bool = False,
    sources: str | os.PathLike | None = None,
) -> dict:
    """Simulates a scan dataset into `out` and returns its manifest (also `out/manifest.json`).

    sources: a ShapeNet-layout folder (say, real ShapeNet models) whose models are what gets
    scanned: scenes hold only its categories, every object an altered model of it. Its models
    should also be in `cads` for the ground truth to be able to name them.
    """
    if protocol not in ("seen", "unseen"):
        raise ValueError(f"`protocol` must be 'seen' or 'unseen', got {protocol!r}")
    if boxes not in ("gt", "predicted"):
        raise ValueError(f"`boxes` must be 'gt' or 'predicted', got {boxes!r}")
    if preset not in PRESETS:
        raise ValueError(f"`preset` must be one of {sorted(PRESETS)}, got {preset!r}")
    cfg = config or PRESETS[preset]
    scenes = DEFAULT_SCENES[preset] if scenes is None else int(scenes)
    if scenes < 3:
        raise ValueError(f"`scenes` must be >= 3 (one per split at least), got {scenes}")
    if workers < 1:
        raise ValueError(f"`workers` must be >= 1, got {workers}")
    cads_dir, out_dir = Path(cads), Path(out)
    if not cads_dir.is_dir():
        raise FileNotFoundError(f"`--cads`: no such folder: {cads_dir}")
    if out_dir.exists() and any(out_dir.iterdir()):
        raise FileExistsError(f"`--out`: {out_dir} exists and is not empty")
    from readers.shapenet import read_catalog
    from synth.scans.sources import available_synsets

    database = check_database(read_catalog(cads_dir), protocol, cfg.min_models)
    missing = [SYNSET_NAMES[s] for s in database if s not in available_synsets()]
    if missing:
        raise ValueError(f"synth.cads has no procedural family for: {', '.join(missing)}")
    scanned = _read_sources(sources, protocol) if sources is not None else {}

    t0 = time.perf_counter()
    # a crashed or interrupted run leaves nothing behind that could look complete
    with staged_folder(out_dir, "scans") as staging:
        manifest = _simulate_into(staging, database, cfg, scenes, seed, protocol, boxes,
                                  preset, workers, progress, t0, scanned)
    manifest["_timing_s"]["total"] = round(time.perf_counter() - t0, 2)
    return manifest


def _read_sources(sources: str | os.PathLike, protocol: str) -> dict[str, list[tuple[str, str]]]:
    """Returns synset -> (cad_id, mesh path) of the `sources` models the simulator knows the category of."""
    from readers.shapenet import read_catalog

    folder = Path(sources)
    if not folder.is_dir():
        raise FileNotFoundError(f"`--sources`: no such folder: {folder}")
    out: dict[str, list[tuple[str, str]]] = {}
    for e in read_catalog(folder):
        if e.synset in SYNSET_NAMES:
            out.setdefault(e.synset, []).append((e.cad_id, str(e.mesh_path)))
    for split in ("train", "val", "test"):
        if not {CATEGORY_SYNSETS[c] for c in protocol_categories(protocol, split)} & set(out):
            raise ValueError(f"`--sources`: {folder} holds no model of a category the {protocol} "
                             f"protocol's {split} scenes may hold")
    return out


def _simulate_into(staging: Path, database: dict, cfg: ScanConfig, scenes: int,
                   seed: int, protocol: str, boxes: str, preset: str, workers: int,
                   progress: bool, t0: float, scanned: dict) -> dict:
    cad_info = _voxelize_database(database, cfg, workers, progress)
    t_db = time.perf_counter() - t0
    results = _simulate_scenes(staging, database, cfg, scenes, seed, protocol, boxes, workers,
                               progress, scanned)
    t_scenes = time.perf_counter() - t0 - t_db
    gt = _rank_ground_truth(results, database, cad_info, cfg)
    counts = _write_dataset(staging, results, gt, cad_info, cfg, protocol)
    manifest = {
        "format_version": FORMAT_VERSION, "kind": "cadret.synth.scans",
        "protocol": protocol, "boxes": boxes, "preset": preset, "seed": int(seed),
        "scenes": scenes, "objects": counts, "cad_database": {"models": len(cad_info),
                                                             "categories": sorted(database)},
        "config": _jsonable(replace(cfg).to_dict()), "files": _file_hashes(staging),
        "altered_objects": sum(1 for r in results for o in r.objects if o["source"] != "fresh"),
    }
    if scanned:
        manifest["sources"] = {SYNSET_NAMES[s]: len(v) for s, v in sorted(scanned.items())}
    write_manifest(staging / "manifest.json", manifest)  # last: the run is complete
    manifest["_timing_s"] = {"database": round(t_db, 2), "scenes": round(t_scenes, 2)}
    return manifest


def _voxelize_database(database: dict, cfg: ScanConfig, workers: int, progress: bool) -> dict[str, dict]:
    """Returns cad_id -> solid box-filled grid, scale and box of every database CAD."""
    cad_items = [(e.cad_id, str(e.mesh_path), cfg.resolution, cfg.padding)
                 for s in sorted(database) for e in database[s]]
    return {c["cad_id"]: c for c in _pool_map(_voxelize_cad, cad_items, workers, "cads", progress)}


def _simulate_scenes(staging: Path, database: dict, cfg: ScanConfig, scenes: int, seed: int,
                     protocol: str, boxes: str, workers: int, progress: bool,
                     scanned: dict) -> list[SceneResult]:
    """Simulates every scene into `staging/scans`; returns the results in scene order."""
    splits = assign_splits(scenes, seed, cfg.splits)
    db_paths = {s: [(e.cad_id, str(e.mesh_path)) for e in database[s]] for s in database}

    def categories(split: str) -> tuple[str, ...]:
        names = protocol_categories(protocol, split)
        return tuple(n for n in names if CATEGORY_SYNSETS[n] in scanned) if scanned else names

    jobs = [SceneJob(scene_id=f"scene{i:04d}_00", split=splits[i], seed=scene_seed(seed, i),
                     categories=categories(splits[i]), config=cfg, boxes=boxes,
                     out_dir=str(staging / "scans"), database=db_paths, sources=scanned)
            for i in range(scenes)]
    return list(_pool_map(_run_scene, jobs, workers, "scenes", progress))


def _rank_ground_truth(results: list[SceneResult], database: dict, cad_info: dict,
                       cfg: ScanConfig) -> dict[str, list[tuple[str, float]]]:
    """Returns object key -> top-3 database CADs of its category by similarity to the clean instance."""
    gt: dict[str, list[tuple[str, float]]] = {}
    objects = [(r, o) for r in results for o in r.objects]
    res3 = cfg.resolution**3
    for synset in sorted({o["synset"] for _, o in objects}):
        sel = [(r, o) for r, o in objects if o["synset"] == synset]
        ids = [e.cad_id for e in database[synset]]
        db_occ = np.stack([np.unpackbits(cad_info[i]["occ"])[:res3] for i in ids])
        db_scale = np.stack([cad_info[i]["scale"] for i in ids])
        q_occ = np.stack([np.unpackbits(o["clean_occ"])[:res3] for _, o in sel])
        q_scale = np.stack([o["clean_scale"] for _, o in sel])
        ranked = rank_ground_truth(similarity_matrix(q_occ, q_scale, db_occ, db_scale), ids, TOP_K)
        for (r, o), rk in zip(sel, ranked, strict=True):
            gt[f"{r.scene_id}:{o['index']}"] = rk
    return gt


def _aligned_model(o: dict, best_id: str, info: dict) -> dict:
    """Returns the Scan2CAD `aligned_models` entry of one object (its top-1 CAD)."""
    c, e, rot = o["gt_box"]
    return {
        "catid_cad": o["synset"], "id_cad": best_id.split("/", 1)[1], "sym": SYM_NONE,
        "trs": _trs_for(c, e, rot, info["center"], info["extents"]),
        "bbox": [round(float(x) / 2, 6) for x in info["extents"]],
        "center": [round(float(x), 6) for x in info["center"]],
        "keypoints_scan": {"n_keypoints": 0, "position": []},
        "keypoints_cad": {"n_keypoints": 0, "position": []},
    }


def _write_dataset(staging: Path, results: list[SceneResult], gt: dict, cad_info: dict,
                   cfg: ScanConfig, protocol: str) -> dict[str, int]:
    """Writes the annotations, ground truth, crop files and splits; returns objects per split."""
    annotations, truth = [], {}
    crops: dict[str, list] = {"train": [], "val": [], "test": []}
    for r in results:
        aligned = []
        for o in r.objects:
            key = f"{r.scene_id}:{o['index']}"
            aligned.append(_aligned_model(o, gt[key][0][0], cad_info[gt[key][0][0]]))
            truth[key] = GroundTruthEntry(
                category=o["synset"], category_name=SYNSET_NAMES.get(o["synset"], o["synset"]),
                split=r.split, source=o["source"], ranked=tuple(gt[key]))
            crops[r.split].append((key, o))
        annotations.append({
            "id_scan": r.scene_id,
            "trs": {"translation": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0], "scale": [1.0, 1.0, 1.0]},
            "n_aligned_models": len(aligned), "aligned_models": aligned,
        })
    write_annotations(staging / "full_annotations.json", annotations)
    write_ground_truth(staging / "evaluation.json", truth, {
        "definition": "IoU(solid 32^3 box-filled grids) * exp(-|scale_a - scale_b|^2 / (2 tau^2))",
        "tau": SCALE_TAU, "top_k": TOP_K, "reference": "clean instance"})
    for split, items in crops.items():
        write_crops(staging / "crops" / f"{split}.npz", _split_crops(items, cfg.resolution))
    write_splits(splits_path(staging), Splits(
        protocol, *(tuple(r.scene_id for r in results if r.split == s) for s in ("train", "val", "test"))))
    return {split: len(items) for split, items in crops.items()}


def _file_hashes(staging: Path) -> dict[str, str]:
    names = ["full_annotations.json", "evaluation.json", "splits.json",
             *[f"crops/{s}.npz" for s in ("train", "val", "test")]]
    return {name: sha256_file(staging / name) for name in names}


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _split_crops(items: list[tuple[str, dict]], resolution: int) -> ScanCrops:
    """Returns one split's crops (object key, scene record) as the crop file holds them."""
    n, r = len(items), resolution

    def grids(name: str) -> np.ndarray:
        if not n:
            return np.zeros((0, r, r, r), bool)
        packed = np.stack([o[name] for _, o in items])
        return np.unpackbits(packed, axis=1, count=r**3).astype(bool).reshape(n, r, r, r)

    def box(part: int, shape: tuple[int, ...]) -> np.ndarray:
        return np.stack([o["crop_box"][part] for _, o in items]) if n else np.zeros(shape)

    return ScanCrops(
        occupancy=grids("occupancy"), mask=grids("mask"),
        scale=np.stack([o["scale"] for _, o in items]) if n else np.zeros((0, 3), np.float32),
        category=[o["synset"] for _, o in items], object_key=[k for k, _ in items],
        box_center=box(0, (0, 3)), box_extents=box(1, (0, 3)), box_rotation=box(2, (0, 3, 3)),
    )
