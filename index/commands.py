"""`cadret index build`: catalog -> voxels -> embeddings -> FAISS index, persisted with a manifest;
`cadret index versions | export | import`: a store's versions, and snapshots of them between
stores (the same self-checking archives as the service's snapshot endpoints)."""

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
    p.add_argument("--index-type", choices=("flat", "hnsw", "ivf"), default="flat")
    p.add_argument("--cache-dir", type=Path, default=None,
                   help="voxel/embedding caches (default $CADRET_CACHE_DIR or ~/.cache/cadret)")
    p.add_argument("--batch", type=int, default=64, help="objects per encoder call")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.set_defaults(func=_build)

    store_help = "index store folder (default $CADRET_INDEX_DIR, else $CADRET_CACHE_DIR/index)"
    v = sub.add_parser("versions", help="list a store's versions (live, pinned, count, hashes)")
    v.add_argument("--store", type=Path, default=None, help=store_help)
    v.set_defaults(func=_versions)
    e = sub.add_parser("export", help="write a version as a self-checking snapshot archive (tar)")
    e.add_argument("--store", type=Path, default=None, help=store_help)
    e.add_argument("--version", default=None, help="version to export (default: the live one)")
    e.add_argument("--out", required=True, help="archive file to write, or - for stdout")
    e.set_defaults(func=_export)
    i = sub.add_parser("import", help="verify a snapshot archive and add its version to a store")
    i.add_argument("archive", help="the archive file, or - for stdin")
    i.add_argument("--store", type=Path, default=None, help=store_help)
    i.add_argument("--activate", action="store_true",
                   help="make it live (the store's CURRENT; a running service follows it)")
    i.add_argument("--pin", action="store_true", help="pin it, so that pruning keeps it")
    i.set_defaults(func=_import)
    p_index.set_defaults(func=lambda args: (p_index.print_help(), 2)[1])


def _store(args: argparse.Namespace):
    import os

    from index.store import IndexStore

    root = args.store or os.environ.get("CADRET_INDEX_DIR") or default_cache_dir() / "index"
    return IndexStore(root)


def _versions(args: argparse.Namespace) -> int:
    store = _store(args)
    infos = store.describe_versions()
    if not infos:
        print(f"no versions in {store.root}")
        return 0
    print(f"{'version':<34} {'live':<5} {'pin':<4} {'count':>6}  {'checkpoint':<12} {'catalog':<12} created")
    for i in infos:
        m = i.manifest
        if m is None:
            print(f"{i.version:<34} {'yes' if i.live else '':<5} {'yes' if i.pinned else '':<4} {i.problem}")
            continue
        print(f"{i.version:<34} {'yes' if i.live else '':<5} {'yes' if i.pinned else '':<4} {m.count:>6}  "
              f"{m.checkpoint_hash[:12]:<12} {m.catalog_hash[:12]:<12} {m.build_time}")
    return 0


def _export(args: argparse.Namespace) -> int:
    import sys

    from cadret.atomic import atomic_write

    store = _store(args)
    version = args.version or store.current_version()
    if version is None:
        raise FileNotFoundError(f"{store.root}: no live version (pass --version)")
    try:
        size, chunks = store.snapshot(version)
    except KeyError as exc:
        raise ValueError(f"--version: {exc.args[0]}") from None
    if args.out == "-":
        for chunk in chunks:
            sys.stdout.buffer.write(chunk)
        sys.stdout.buffer.flush()
        return 0
    with atomic_write(Path(args.out), "wb", permissions=0o666) as handle:
        for chunk in chunks:
            handle.write(chunk)
    print(f"exported {version} ({size} bytes) -> {args.out}")
    return 0


def _import(args: argparse.Namespace) -> int:
    import sys

    from readers.snapshot import SnapshotError

    store = _store(args)
    source = sys.stdin.buffer if args.archive == "-" else Path(args.archive)
    if isinstance(source, Path) and not source.is_file():
        raise FileNotFoundError(f"{source}: no such archive")
    try:
        manifest, added = store.import_snapshot(source)
    except SnapshotError as exc:
        print(f"cadret index import: error: snapshot {exc.problem}: {exc}", file=sys.stderr)
        return 2
    if args.pin:
        store.pin(manifest.version)
    if args.activate:
        store.set_current(manifest.version)
    what = "added" if added else "already in the store"
    print(f"{manifest.version}: {what} ({manifest.count} CADs){', pinned' if args.pin else ''}"
          f"{', live' if args.activate else ''} -> {store.root}")
    return 0


def _build(args: argparse.Namespace) -> int:
    import time

    import torch
    from tqdm import tqdm

    from index.build import load_or_build
    from model.checkpoint import load_checkpoint

    if args.batch < 1:
        raise ValueError(f"--batch must be >= 1, got {args.batch}")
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
    stored, result = load_or_build(
        args.cads, loaded, args.cache_dir or default_cache_dir(), store_dir=args.out,
        index_type=args.index_type, embed_batch=args.batch, progress=progress,
        checkpoint_path=args.checkpoint,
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
