"""`cadret voxelize`: a mesh or point file -> occupancy (R, R, R) + scale (3,) in an .npz."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    """Adds the `voxelize` sub-command."""
    parser = subparsers.add_parser(
        "voxelize",
        help="voxelise a mesh or point file into a 32^3 occupancy grid + scale vector",
        description=(
            "Voxelise a mesh (OBJ, OFF, PLY, STL, ...; solid, interior filled) or a point file "
            "(.npy, .npz 'points', .xyz/.txt/.pts/.csv, point-only .ply) in its axis-aligned "
            "bounding box, box filled (docs/ARCHITECTURE.md). Writes an .npz with `occupancy` "
            "(R, R, R) bool, `scale` (3,) float32, `extents` (3,) and `center` (3,)."
        ),
    )
    parser.add_argument("path", help="mesh or point file")
    parser.add_argument("--out", required=True, help="output .npz file")
    parser.add_argument("--resolution", type=int, default=32, help="grid side R (default 32)")
    parser.add_argument("--padding", type=int, default=2, help="empty voxels per side (default 2)")
    parser.add_argument(
        "--surface", action="store_true", help="meshes: keep the surface only (no interior fill)"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Voxelises ``args.path`` into ``args.out``; returns the exit status."""
    import io
    from pathlib import Path

    import numpy as np

    from cadret.atomic import atomic_write
    from geometry.grid import GridSpec
    from geometry.mesh import MeshLoadError, load_mesh
    from geometry.points import POINT_SUFFIXES, PointLoadError, load_points
    from geometry.voxelize import mesh_box, voxelize_mesh, voxelize_points

    spec = GridSpec(resolution=args.resolution, padding=args.padding)
    src = Path(args.path)
    if not src.is_file():
        raise FileNotFoundError(f"no such file: {src}")
    kind = "points"
    try:
        if src.suffix.lower() in POINT_SUFFIXES:
            grid, center = _voxelize_point_file(src, spec, load_points, voxelize_points)
        else:
            try:
                mesh = load_mesh(src)
                kind = "mesh"
                box = mesh_box(mesh)
                grid = voxelize_mesh(mesh, spec, solid=not args.surface, box=None)
                center = box.center
            except MeshLoadError:
                if src.suffix.lower() != ".ply":
                    raise
                grid, center = _voxelize_point_file(src, spec, load_points, voxelize_points)
    except (MeshLoadError, PointLoadError) as exc:
        raise ValueError(str(exc)) from exc
    buffer = io.BytesIO()
    np.savez_compressed(
        buffer,
        occupancy=grid.occupancy,
        scale=grid.scale,
        extents=grid.extents,
        center=np.asarray(center, dtype=np.float64),
        resolution=np.int64(spec.resolution),
        padding=np.int64(spec.padding),
    )
    with atomic_write(args.out) as handle:
        handle.write(buffer.getvalue())
    print(
        f"voxelized {kind} {src} -> {args.out}: {grid.count} of {spec.resolution ** 3} voxels "
        f"occupied, scale {[round(float(v), 4) for v in grid.scale]}"
    )
    return 0


def _voxelize_point_file(src, spec, load_points, voxelize_points):
    import numpy as np

    pts = load_points(src)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    ext = hi - lo
    if float(ext.max()) <= 0.0:
        raise ValueError(f"the points of {src} all coincide: no box to voxelise in")
    ext = np.maximum(ext, 1e-3 * float(ext.max()))
    center = (lo + hi) / 2.0
    # the AABB's max faces would land in the first padding voxel; shrink them by a hair
    local = np.minimum(pts - center, ext / 2.0 * (1.0 - 1e-9))
    return voxelize_points(local, ext, spec), center
