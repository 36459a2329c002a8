"""`cadret serve` (uvicorn) and `cadret retrieve` (through cadret.client, or a local index)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(subparsers) -> None:
    """Adds `cadret serve` and `cadret retrieve`."""
    p = subparsers.add_parser("serve", help="run the retrieval service (settings from CADRET_* env)")
    p.add_argument("--host", default=None, help="bind address (CADRET_HOST, default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="port (CADRET_PORT, default 8000)")
    p.add_argument("--cads", type=Path, default=None, help="CAD folder (CADRET_CAD_ROOT)")
    p.add_argument("--checkpoint", type=Path, default=None, help="checkpoint (CADRET_CHECKPOINT)")
    p.add_argument("--cache-dir", type=Path, default=None, help="cache folder (CADRET_CACHE_DIR)")
    p.add_argument("--index-type", choices=("auto", "flat", "hnsw", "ivf"), default=None)
    p.add_argument("--processes", type=int, default=None,
                   help="server processes (CADRET_PROCESSES, default one per core, at most 4)")
    p.set_defaults(func=_serve)

    r = subparsers.add_parser(
        "retrieve", help="retrieve CADs for a voxel grid or points + box (service or local index)"
    )
    src = r.add_mutually_exclusive_group(required=True)
    src.add_argument("--voxels", type=Path, help=".npz with `occupancy` (R,R,R) bool and `scale` (3,)")
    src.add_argument("--points", type=Path, help="points file: .npy (N,3), .npz `points`, .txt/.xyz, .ply/.obj")
    r.add_argument("--center", type=float, nargs=3, metavar=("X", "Y", "Z"), help="box centre (points)")
    r.add_argument("--extents", type=float, nargs=3, metavar=("X", "Y", "Z"), help="box full extents")
    r.add_argument("--yaw", type=float, default=None, help="box yaw in radians about --up")
    r.add_argument("--up", choices=("y", "z"), default=None, help="world up axis for --yaw (default y)")
    r.add_argument("--quaternion", type=float, nargs=4, metavar=("W", "X", "Y", "Z"), default=None)
    r.add_argument("--size", type=float, nargs=3, metavar=("DX", "DY", "DZ"), default=None,
                   help="a world-axis box instead of --extents: sizes along the world axes at "
                        "heading --yaw (0 when absent) about --up (default z here)")
    r.add_argument("--scan2cad", type=Path, default=None, metavar="JSON",
                   help="a Scan2CAD box instead of --center/--extents: a JSON file holding "
                        "{\"trs\": {translation, rotation, scale}, \"bbox\", \"center\"}")
    r.add_argument("--heading-search", type=int, choices=(1, 2, 4), default=4,
                   help="box headings tried per object (default 4: every quarter turn)")
    r.add_argument("--box-search", type=int, choices=(1, 4), default=1,
                   help="boxes each heading is re-ranked in (default 1: the box as given; 4: also 6%% tighter along X, Z, both)")
    r.add_argument("--rerank", type=int, default=None,
                   help="learned candidates re-ranked (default: the service's, 200; 0: off)")
    r.add_argument("--min-score", type=float, default=0.0, help="drop matches scoring below this")
    r.add_argument("--top-k", type=int, default=5)
    r.add_argument("--category", action="append", default=None, help="category filter (repeatable)")
    r.add_argument("--exclude", action="append", default=None, help="CAD id to exclude (repeatable)")
    where = r.add_mutually_exclusive_group()
    where.add_argument("--url", default="http://127.0.0.1:8000", help="service URL (default)")
    where.add_argument("--index", type=Path, default=None, help="query a local index store instead")
    r.add_argument("--checkpoint", type=Path, default=None, help="checkpoint of the local --index")
    r.add_argument("--json", action="store_true", help="print the raw JSON response")
    r.add_argument("--scene-out", type=Path, default=None, metavar="GLB",
                   help="also write the top CAD placed in its box as a GLB scene (POST /retrieve/scene)")
    r.add_argument("--scene-points", action="store_true", help="put the query points in the --scene-out GLB")
    r.set_defaults(func=_retrieve)


def _serve(args: argparse.Namespace) -> int:
    """Runs the service: one process, or ``processes`` server processes on one port
    (service/supervisor.py) that share the index store as one session (service/session.py)."""
    import logging
    import os
    import shutil
    import tempfile
    import uuid

    # the supervisor itself stays light: the server processes import the app
    from service.settings import LOG_FORMAT, Settings

    overrides = {
        k: v
        for k, v in {
            "host": args.host, "port": args.port, "cad_root": args.cads, "checkpoint": args.checkpoint,
            "cache_dir": args.cache_dir, "index_type": args.index_type, "processes": args.processes,
        }.items()
        if v is not None
    }
    settings = Settings(**overrides)
    logging.basicConfig(level=settings.log_level.upper(), format=LOG_FORMAT)
    if settings.processes == 1:
        from service.supervisor import serve

        serve(settings)
        return 0
    # the worker processes read their settings from the environment: pass the flags on
    for key, value in overrides.items():
        os.environ[f"CADRET_{key.upper()}"] = str(value)
    # replicas on several hosts sharing one index store name one session themselves (docs/DEPLOY.md)
    os.environ["CADRET_SERVE_SESSION"] = settings.serve_session or uuid.uuid4().hex
    metrics_dir = tempfile.mkdtemp(prefix="cadret-metrics-")
    os.environ["PROMETHEUS_MULTIPROC_DIR"] = metrics_dir  # before any worker imports prometheus_client
    from service.supervisor import Supervisor, stop_seconds

    try:
        # a process past its shutdown bound is killed: the bound, and a little for the exit
        return Supervisor(settings.processes, settings.host, settings.port,
                          stop_timeout=stop_seconds(settings) + 2.0).run()
    finally:
        shutil.rmtree(metrics_dir, ignore_errors=True)


def _read_points(path: Path):
    import numpy as np

    suffix = path.suffix.lower()
    if suffix == ".npy":
        pts = np.load(path)
    elif suffix == ".npz":
        with np.load(path) as z:
            if "points" not in z:
                raise ValueError(f"--points {path}: no array `points` in the .npz")
            pts = z["points"]
    elif suffix in (".txt", ".xyz", ".csv"):
        pts = np.loadtxt(path, delimiter="," if suffix == ".csv" else None, usecols=(0, 1, 2))
    else:
        import trimesh

        pts = np.asarray(trimesh.load(path, process=False).vertices)
    pts = np.asarray(pts, dtype=np.float32).reshape(-1, 3)
    return pts


def _box(args: argparse.Namespace) -> dict | None:
    """Returns the request box the command-line arguments describe, or None."""
    if args.scan2cad is not None:
        return json.loads(Path(args.scan2cad).read_text())
    if args.size is not None:
        if args.center is None:
            raise ValueError("--size needs --center")
        return {"center": list(args.center), "size": list(args.size), "heading": args.yaw or 0.0,
                "up": args.up or "z"}
    if args.center is None and args.extents is None:
        return None
    if args.center is None or args.extents is None:
        raise ValueError("--center and --extents go together")
    rotation = {"quaternion": [1.0, 0.0, 0.0, 0.0]}
    if args.yaw is not None:
        rotation = {"yaw": args.yaw, "up": args.up or "y"}
    elif args.quaternion is not None:
        rotation = {"quaternion": list(args.quaternion)}
    return {"center": list(args.center), "extents": list(args.extents), "rotation": rotation}


def _query(args: argparse.Namespace) -> tuple[dict, dict]:
    """Returns the query object (numpy arrays, as cadret.client takes them) and the request's
    other fields described by the command-line arguments."""
    import numpy as np

    box = _box(args)
    if args.voxels is not None:
        with np.load(args.voxels) as z:
            if "occupancy" not in z:
                raise ValueError(f"--voxels {args.voxels}: no array `occupancy` in the .npz")
            occ = np.asarray(z["occupancy"]).astype(bool)
            scale = np.asarray(z["scale"]) if "scale" in z else None
        if occ.ndim == 1:  # bit-packed, as in the crop files
            raise ValueError(f"--voxels {args.voxels}: `occupancy` must be an (R, R, R) grid")
        obj = {"voxels": occ}
        if scale is not None:
            obj["scale"] = scale
        if box is not None:
            obj["box"] = box
    else:
        if box is None:
            raise ValueError("--points needs --center and --extents (the object's box)")
        obj = {"points": _read_points(args.points), "box": box}
    options = {"top_k": args.top_k, "heading_search": args.heading_search, "box_search": args.box_search,
               "min_score": args.min_score}
    if args.rerank is not None:
        options["rerank"] = args.rerank
    if args.category:
        options["categories"] = args.category
    if args.exclude:
        options["exclude"] = args.exclude
    return obj, options


def _local_retrieve(body: dict, index_dir: Path, checkpoint: Path | None) -> dict:
    """Answers a /retrieve body from a local index store through the service's pipeline
    (``service.query.retrieve``, the service's limits), without a server."""
    import asyncio

    from index.store import IndexStore
    from model.checkpoint import load_checkpoint
    from service.batcher import MicroBatcher, embed_batch
    from service.query import Limits, retrieve
    from service.schemas import RetrieveRequest
    from service.serving_index import serving_index_of
    from service.settings import Settings

    if checkpoint is None:
        raise ValueError("--index needs --checkpoint (the checkpoint the index was built with)")
    loaded = load_checkpoint(checkpoint)
    stored = IndexStore(index_dir).load(expected_checkpoint_hash=loaded.content_hash)
    settings = Settings()
    serving = serving_index_of(stored, loaded, checkpoint, Path(stored.manifest.catalog_root),
                               precision=settings.query_precision)
    request = RetrieveRequest.model_validate(body)

    async def run() -> dict:
        batcher = MicroBatcher(embed_batch, workers=0)
        await batcher.start()
        try:
            return await retrieve(request, serving, batcher.embed, Limits.from_settings(settings),
                                  serving.calibration)
        finally:
            await batcher.stop()

    return asyncio.run(run())


def _retrieve(args: argparse.Namespace) -> int:
    """Answers one object through the service (cadret.client) or a local index store."""
    from cadret.client import (
        CadretClient,
        CadretConnectionError,
        CadretError,
        RetrieveResult,
        encode_request,
    )

    if args.top_k < 1:
        raise ValueError(f"--top-k must be >= 1, got {args.top_k}")
    if args.index is not None and args.scene_out is not None:
        raise ValueError("--scene-out needs the service (--url): the scene is built by POST /retrieve/scene")
    obj, options = _query(args)
    if args.index is not None:
        from service.errors import ServiceError

        try:
            answer = _local_retrieve(encode_request([obj], **options), args.index, args.checkpoint)
        except ServiceError as exc:
            raise ValueError(exc.message) from None
        _print_result(RetrieveResult.from_json(answer), args.json)
        return 0
    try:
        with CadretClient(args.url, timeout=60.0) as cadret:
            _print_result(cadret.retrieve([obj], **options), args.json)
            if args.scene_out is not None:
                from cadret.atomic import SHARED, write_bytes_atomic

                glb = cadret.retrieve_scene([obj], include_points=args.scene_points, **options)
                write_bytes_atomic(args.scene_out, glb, permissions=SHARED)
                print(f"scene: {args.scene_out} ({len(glb):,} bytes)", file=sys.stderr)
    except CadretConnectionError as exc:
        print(f"cadret retrieve: cannot reach {args.url}: {exc.message}", file=sys.stderr)
        return 1
    except CadretError as exc:
        print(f"cadret retrieve: {exc}", file=sys.stderr)
        return 1
    return 0


def _print_result(result, as_json: bool) -> None:
    """Prints a RetrieveResult of one object: its JSON, or one line per match."""
    if as_json:
        print(json.dumps(result.raw, indent=2))
        return
    answer = result.results[0]
    print(f"index {result.index_version}  confidence {answer.confidence:.3f}")
    for warning in answer.warnings:
        print(f"warning: {warning}")
    for match in answer.matches:
        print(f"{match.rank:>3}  {match.score:.4f}  {match.cad_id}  ({match.category})  "
              f"cosine {match.similarity:.4f}  turns {match.heading_turns}")
