"""`cadret index build`: catalog -> voxels -> embeddings -> FAISS index, persisted with a manifest."""

from __future__ import annotations

import argparse
from pathlib import Path

from cadret.paths import default_cache_dir


def register(subparsers) -> None:
    """Adds `cadret index build`."""
    p_index = subparsers.add_parser("index", help="build the CAD index (FAISS) of a CAD folder")
    sub = p_index.add_subparsers(dest="index_command", metavar="ACTION")
    p = sub.add_parser("build", help="voxelise, embed and index a CAD folder; persist it atomically")
    p.add_argument("--cads", type=Path, required=True, help="CAD folder (ShapeNet v1/v2 layout)")
    p.add_argument("--checkpoint", type=Path, required=True, help="encoder checkpoint folder")
    p.add_argument("--out", type=Path, required=True, help="index store folder (versions + CURRENT)")
    p.add_argument("--index-type", choices=("auto", "flat", "hnsw", "ivf"), default="auto",
                   help="auto (default): flat up to 25,000 CADs, HNSW above (docs/benchmarks/scale.md)")
    p.add_argument("--cache-dir", type=Path, default=None,
                   help="voxel/embedding caches (default $CADRET_CACHE_DIR or ~/.cache/cadret)")
    p.add_argument("--batch", type=int, default=64, help="objects per encoder call")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default=None,
                   help="where the encoder runs (default $CADRET_DEVICE or cpu; cuda: half precision)")
    p.add_argument("--workers", type=int, default=None,
                   help="voxelising processes of the local engine (default: one per core)")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="ray: voxelise and embed on a Ray cluster (pip install 'cadret[distributed]')")
    p.add_argument("--address", default=None,
                   help="with --engine ray: the cluster (`ray start --head` prints it); "
                   "default: a local Ray instance")
    p.add_argument("--ray-cpus", type=int, default=None,
                   help="with --engine ray and no --address: CPUs of the local Ray instance")
    p.set_defaults(func=_build)
    p_index.set_defaults(func=lambda args: (p_index.print_help(), 2)[1])


def _build(args: argparse.Namespace) -> int:
    import os
    import time

    import torch
    from tqdm import tqdm

    from index.build import load_or_build
    from model.checkpoint import load_checkpoint

    if args.batch < 1:
        raise ValueError(f"--batch must be >= 1, got {args.batch}")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    device = args.device or os.environ.get("CADRET_DEVICE", "cpu")
    if args.threads:
        torch.set_num_threads(args.threads)
    if not args.cads.is_dir():
        raise FileNotFoundError(f"--cads {args.cads} is not a folder")
    loaded = load_checkpoint(args.checkpoint)
    loaded.encoder.eval()
    bars: dict[str, tqdm] = {}

    def progress(stage: str, done: int, total: int) -> None:
        if stage not in ("voxelize", "embed", "validate"):
            return
        bar = bars.get(stage)
        if bar is None:
            # disable=None: no bar when stderr is not a terminal (logs, CI)
            bar = bars[stage] = tqdm(total=total, desc=stage, unit="cad", leave=False, disable=None)
        if done > bar.n:
            bar.update(done - bar.n)  # through update, so the rate is CADs per second

    t0 = time.perf_counter()
    cache_dir = args.cache_dir or default_cache_dir()
    if args.engine == "ray":
        from index.ray_build import fill_caches_with_ray

        filled = fill_caches_with_ray(args.cads, args.checkpoint, cache_dir, address=args.address,
                                      num_cpus=args.ray_cpus, batch=args.batch, device=device)
        print(f"ray: {filled.voxelized} voxelised, {filled.embedded} embedded on the cluster "
              f"in {filled.seconds:.1f} s")
    stored, result = load_or_build(
        args.cads, loaded, cache_dir, store_dir=args.out,
        index_type=args.index_type, embed_batch=args.batch, progress=progress,
        checkpoint_path=args.checkpoint, workers=args.workers, device=device,
    )
    for bar in bars.values():
        bar.close()
    m = stored.manifest
    what = "already up to date" if result is None else (
        f"{result.voxelized} voxelised, {result.embedded} embedded, {len(result.skipped)} skipped"
    )
    print(
        f"index {m.version}: {m.count} CADs, dim {m.dimension}, {m.index_type}, {what}, "
        f"{time.perf_counter() - t0:.1f} s -> {stored.path}"
    )
    return 0
