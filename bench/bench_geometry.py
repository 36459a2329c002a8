"""Geometry benchmarks: solid voxelisation of the real ShapeNet chairs at 32^3, and cropping +
voxelising a 100k-point cloud in an oriented box. Prints medians (ms) and the targets.

    nice .venv/bin/python bench/bench_geometry.py [--repeats 30]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from geometry import GridSpec, OrientedBox, load_mesh, voxelize_crop, voxelize_mesh  # noqa: E402

REALDATA = ROOT.parent / "shared" / "realdata"


def median_ms(fn, repeats: int, clock=time.perf_counter) -> float:
    fn()  # warm-up (imports, caches)
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return float(np.median(times) * 1e3)


def cpu_ms(fn, repeats: int) -> float:
    """Median CPU time of this process: less sensitive than wall time to a busy shared machine."""
    return median_ms(fn, repeats, time.process_time)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    spec = GridSpec()

    chairs = sorted((REALDATA / "shapenet-v2" / "03001627").glob("*/models/model_normalized.obj"))
    if chairs:
        print("solid voxelisation at 32^3 of real ShapeNet chairs (target: median <= 50 ms)")
        for path in chairs:
            mesh = load_mesh(path)
            load = median_ms(lambda p=path: load_mesh(p), max(3, args.repeats // 5))
            vox = median_ms(lambda m=mesh: voxelize_mesh(m, spec, solid=True), args.repeats)
            vox_cpu = cpu_ms(lambda m=mesh: voxelize_mesh(m, spec, solid=True), args.repeats)
            surf = median_ms(lambda m=mesh: voxelize_mesh(m, spec, solid=False), args.repeats)
            print(
                f"  {path.parent.parent.name}  faces {len(mesh.faces):6d}  "
                f"voxelize solid {vox:6.1f} ms (cpu {vox_cpu:6.1f} ms)  surface {surf:6.1f} ms  "
                f"(load_mesh {load:6.1f} ms)"
            )
    else:
        print(f"no ShapeNet chairs under {REALDATA}; skipping the mesh benchmark")

    rng = np.random.default_rng(0)
    box = OrientedBox.from_yaw([1.0, 2.0, 0.5], [1.2, 0.9, 0.6], 0.7, up="z")
    # 100k points: half in and around the box, half elsewhere in a 4 m room
    near = box.box_to_world(rng.uniform(-0.7, 0.7, (50_000, 3)) * box.extents)
    far = rng.uniform(-2.0, 2.0, (50_000, 3))
    points = np.concatenate([near, far])
    crop = median_ms(lambda: voxelize_crop(points, box, spec), args.repeats)
    crop_cpu = cpu_ms(lambda: voxelize_crop(points, box, spec), args.repeats)
    kept = voxelize_crop(points, box, spec).count
    print(
        f"crop + voxelise 100k points in a box: median {crop:.2f} ms (cpu {crop_cpu:.2f} ms; "
        f"target <= 10 ms), {kept} voxels"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
