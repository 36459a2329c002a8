"""Writes a procedural CAD database in the ShapeNetCore v2 layout, atomically.

Layout (per model)::

    <out>/<synset>/<model_id>/models/model_normalized.obj
    <out>/<synset>/<model_id>/models/model_normalized.json          # id, numVertices, min, max, centroid
    <out>/<synset>/<model_id>/models/model_normalized.params.json   # family + parameters (evaluation only)
    <out>/taxonomy.json                                             # ShapeNet-style taxonomy of our categories
    <out>/catalog.json                                              # manifest, written last

Everything is generated into ``<out>.tmp-<pid>`` and renamed onto ``<out>`` only after
``catalog.json`` is written and synced, so an interrupted run never leaves a folder that
looks complete. Each model depends only on (seed, synset, index): the bytes are identical
whatever the number of worker processes.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import time
from pathlib import Path

from readers.shapenet import write_catalog_manifest, write_taxonomy
from synth.cads.categories import CATEGORIES, allocate, resolve

MODEL_FILES = ("model_normalized.obj", "model_normalized.json", "model_normalized.params.json")


def _write_model(task: tuple[str, int, int, str]) -> dict:
    """Builds and writes one model into the staging root; returns its catalog entry."""
    from synth.cads.cad_model import (
        GENERATOR,
        build,
        model_id,
        model_rng,
        obj_text,
        params_json,
        shapenet_json,
    )

    synset, index, seed, root = task
    mid = model_id(seed, synset, index)
    m = build(synset, model_rng(seed, synset, index))
    d = Path(root) / synset / mid / "models"
    d.mkdir(parents=True)
    obj = obj_text(m.vertices, m.faces, f"{GENERATOR} {synset}/{mid} family={m.family}").encode()
    (d / MODEL_FILES[0]).write_bytes(obj)
    (d / MODEL_FILES[1]).write_text(shapenet_json(mid, m.vertices))
    (d / MODEL_FILES[2]).write_text(params_json(mid, m, seed, index))
    return {
        "id": f"{synset}/{mid}",
        "family": m.family,
        "index": index,
        "numVertices": int(len(m.vertices)),
        "numFaces": int(len(m.faces)),
        "obj_sha256": hashlib.sha256(obj).hexdigest(),
    }


def _check_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"out: {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ValueError(f"out: {out} exists and is not empty (pass --force to replace it)")
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"out: cannot create parent folder {parent}: {exc.strerror}") from exc
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"out: parent folder {parent} is not writable")


def taxonomy(counts: dict[str, int]) -> list[dict]:
    """Returns ShapeNet ``taxonomy.json`` entries for the generated categories."""
    return [{"synsetId": s, "name": CATEGORIES[s].name, "children": [], "numInstances": n}
            for s, n in counts.items()]


def generate_database(out: str | os.PathLike, count: int, seed: int = 0,
                      categories: list[str] | None = None, workers: int = 2,
                      force: bool = False, progress: bool = False) -> dict:
    """Writes ``count`` models under ``out``; returns the catalog (also ``out/catalog.json``).

    categories: synset ids or names; None means all 18 with the default (Scan2CAD-like)
    proportions. workers: processes used (the output does not depend on it).
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: must be a positive integer, got {workers!r}")
    synsets = None if categories is None else [resolve(c) for c in categories]
    counts = allocate(count, synsets)
    out = Path(out)
    _check_out(out, force)
    staging = out.with_name(f"{out.name}.tmp-{os.getpid()}")
    if staging.exists():
        shutil.rmtree(staging)
    try:
        staging.mkdir()
    except OSError as exc:
        raise ValueError(f"out: cannot write next to {out}: {exc.strerror}") from exc
    tasks = [(s, i, seed, str(staging)) for s, n in counts.items() for i in range(n)]
    t0 = time.perf_counter()
    try:
        entries = _run(tasks, workers, progress)
        ids = [e["id"] for e in entries]
        if len(set(ids)) != len(ids):  # a 128-bit collision would be a bug, not luck
            raise RuntimeError("model ids collide")
        write_taxonomy(staging / "taxonomy.json", taxonomy(counts))
        catalog = {
            "format": "shapenet-v2",
            "generator": "cadret.synth.cads/1",
            "seed": seed,
            "count": len(entries),
            "normalisation": "bbox centre at origin, bbox diagonal 1, +Y up, front -Z",
            "categories": {s: {"name": CATEGORIES[s].name, "count": n} for s, n in counts.items()},
            "models": sorted(entries, key=lambda e: e["id"]),
        }
        write_catalog_manifest(staging / "catalog.json", catalog)
        _publish(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    catalog["seconds"] = time.perf_counter() - t0
    return catalog


def _run(tasks: list, workers: int, progress: bool) -> list[dict]:
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), unit="model", desc="synth cads")
    entries = []
    if workers == 1 or len(tasks) < 64:
        for t in tasks:
            entries.append(_write_model(t))
            if bar:
                bar.update()
    else:
        from cadret.pool import worker_pool

        # the service generates its default database while request threads may import
        with worker_pool(workers, preload=("synth.cads.cad_model",)) as pool:
            for e in pool.imap_unordered(_write_model, tasks, chunksize=16):
                entries.append(e)
                if bar:
                    bar.update()
    if bar:
        bar.close()
    return entries


def _publish(staging: Path, out: Path) -> None:
    """Moves the finished staging folder onto ``out`` (replacing an old one if present)."""
    old = None
    if out.exists():
        old = out.with_name(f"{out.name}.old-{os.getpid()}")
        os.replace(out, old)
    os.replace(staging, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
