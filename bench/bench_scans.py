"""Benchmark of the scan simulator: rasteriser vs trimesh ray casting, per-stage costs, and
scenes / training objects per hour at the default preset.

Run: nice .venv/bin/python bench/bench_scans.py --cads DIR [--scenes 16] [--workers 2]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def _ray_vs_raster(room, intr, pose) -> dict:
    import trimesh

    from synth.scans.sensor import pixel_rays, render_depth

    t = []
    for _ in range(3):
        t0 = time.perf_counter()
        depth, _ = render_depth(room.vertices, room.faces, intr, pose)
        t.append(time.perf_counter() - t0)
    mesh = trimesh.Trimesh(room.vertices, room.faces, process=False)
    rays = pixel_rays(intr).reshape(-1, 3) @ pose[:3, :3].T
    sub = rays[:: 16]  # a 1/16 subsample: the full image takes too long
    t0 = time.perf_counter()
    try:
        mesh.ray.intersects_location(np.repeat(pose[None, :3, 3], len(sub), 0), sub,
                                     multiple_hits=False)
        t_ray = (time.perf_counter() - t0) * 16
    except ImportError as exc:  # trimesh's fallback ray engine needs rtree, not installed here
        print(f"trimesh.ray unavailable: {exc}")
        t_ray = float("nan")
    return {"raster_ms": 1000 * statistics.median(t), "trimesh_ray_ms_full_frame_est": 1000 * t_ray,
            "ray_engine": type(mesh.ray).__module__, "faces": int(len(room.faces))}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cads", required=True)
    ap.add_argument("--scenes", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from readers.shapenet import read_catalog
    from synth.scans.presets import CATEGORY_SYNSETS, PRESETS
    from synth.scans.scene import SceneJob, scan_room, simulate_scene
    from synth.scans.simulate import check_database, run_scans, scene_seed

    cfg = PRESETS["default"]
    db = check_database(read_catalog(args.cads), "seen", cfg.min_models)
    paths = {s: [(e.cad_id, str(e.mesh_path)) for e in db[s]] for s in db}
    with tempfile.TemporaryDirectory() as tmp:
        # per-stage costs on 3 scenes in this process
        stage = {"scene_s": [], "objects": []}
        for i in range(3):
            job = SceneJob(f"scene{i:04d}_00", "train", scene_seed(0, i), tuple(CATEGORY_SYNSETS),
                           cfg, "gt", tmp, paths)
            t0 = time.perf_counter()
            res = simulate_scene(job, keep_debug=True)
            stage["scene_s"].append(time.perf_counter() - t0)
            stage["objects"].append(len(res.objects))
        room = res.debug["room"]
        rng = np.random.default_rng(0)
        t0 = time.perf_counter()
        scan_room(room, cfg, rng)
        t_scan = time.perf_counter() - t0
        rv = _ray_vs_raster(room, cfg.intrinsics, res.debug["poses"][0])
        print(f"render one {cfg.intrinsics.width}x{cfg.intrinsics.height} frame ({rv['faces']} faces): "
              f"raster {rv['raster_ms']:.1f} ms, trimesh.ray ({rv['ray_engine']}) ~{rv['trimesh_ray_ms_full_frame_est']:.0f} ms "
              f"-> ratio {rv['trimesh_ray_ms_full_frame_est'] / rv['raster_ms']:.0f}x")
        print(f"scan_room ({cfg.frames} frames render+noise+fuse): {t_scan:.2f} s")
        print(f"simulate_scene median {statistics.median(stage['scene_s']):.2f} s, "
              f"objects/scene {np.mean(stage['objects']):.1f}")
        # the driver end to end
        out = Path(tmp) / "run"
        import resource

        def cpu() -> float:
            a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
            return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

        c0 = cpu()
        t0 = time.perf_counter()
        m = run_scans(args.cads, out, scenes=args.scenes, seed=0, preset="default", workers=args.workers)
        wall = time.perf_counter() - t0
        cpu_s = cpu() - c0
        objs = sum(m["objects"].values())
        per_scene = (wall - m["_timing_s"]["database"]) / args.scenes
        train_share = m["objects"]["train"] / max(objs, 1)
        print(f"run_scans default preset: {args.scenes} scenes, {objs} objects, workers={args.workers}: "
              f"{wall:.1f} s (database {m['_timing_s']['database']:.1f} s), {per_scene:.2f} s/scene wall")
        scenes_10k = int(np.ceil(10_000 / (objs / args.scenes) / max(train_share, 1e-9)))
        print(f"objects/scene {objs / args.scenes:.2f}; scenes for 10k training objects ~{scenes_10k}; "
              f"estimated wall {scenes_10k * per_scene / 60:.1f} min + database")
        print(f"CPU time {cpu_s:.1f} s = {cpu_s / args.scenes:.2f} CPU-s/scene -> on 2 dedicated cores "
              f"{scenes_10k * cpu_s / args.scenes / 2 / 60:.1f} min for 10k training objects")
        import os

        print(f"load average during the run: {os.getloadavg()}")
        size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
        print(f"output size {size / 1e6:.1f} MB ({size / args.scenes / 1e6:.2f} MB/scene)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
