"""Shared plumbing of the trained baselines: short seeded training runs cached on disk.

A trained baseline is cached as a model checkpoint (``model.checkpoint`` format) under
``<cache>/baselines/<name>-<key>/``, where the key hashes everything the weights depend on
(method, hyper-parameters, seed, the training crop file, the CAD ids, and for the supervised
baseline the ground-truth file), so re-running ``cadret evaluate`` does not retrain and a
changed input never serves stale weights.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cadret.digest import sha256_file
from evaluation.baselines.base import MethodResult, cosine_scores

FAST_ARCH = "fast"  # the lean CPU architecture keeps every baseline to about a minute
MAX_SHIFT = 2  # voxels per axis, the method's augmentation (model.train.random_shift, zero-filled)


def ids_digest(ids) -> str:
    """Returns the sha256 hex digest of a list of ids (e.g. the CAD database trained against)."""
    return hashlib.sha256("\n".join(map(str, ids)).encode()).hexdigest()


def cache_key(parts: dict) -> str:
    """Returns a 16-hex key of a JSON-serialisable description of a training run."""
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def cached_encoder(
    cache_dir: Path, name: str, key_parts: dict, train: Callable[[], object], retrain: bool = False
):
    """Returns (encoder, train_seconds, checkpoint dir): loaded from the cache or trained now.

    ``train()`` must return a ``model.encoder.Encoder``; it is saved with
    ``model.checkpoint.save_checkpoint`` together with ``key_parts`` as its record.
    """
    from model.checkpoint import load_checkpoint, save_checkpoint

    folder = Path(cache_dir) / "baselines" / f"{name}-{cache_key(key_parts)}"
    if (folder / "config.json").is_file() and not retrain:
        return load_checkpoint(folder).encoder, 0.0, folder
    t0 = time.perf_counter()
    encoder = train()
    seconds = time.perf_counter() - t0
    save_checkpoint(folder, encoder, {"baseline": name, "train_seconds": seconds, **key_parts})
    return encoder, seconds, folder


def key_parts(name: str, benchmark, context, **parts) -> dict:
    """Returns the cache-key parts every trained baseline shares, updated with ``parts``.

    Shared: the method name, the architecture, the seed and the inputs the weights depend on
    (training crop file, CAD ids, grid resolution); ``parts`` adds the method's own settings.
    """
    return {
        "method": name, "arch": FAST_ARCH, "seed": context.seed,
        "train_crops": sha256_file(benchmark.train_crop_file),
        "cads": ids_digest(benchmark.cad_ids), "resolution": benchmark.resolution, **parts,
    }


def trained_result(
    benchmark, context, name: str, key: dict, train: Callable[[], object], notes: dict
) -> MethodResult:
    """Returns the retrieval result of an encoder trained by ``train()`` or loaded from the cache.

    The result carries the training time (0 when cached) and ``notes`` after the checkpoint
    folder.
    """
    encoder, seconds, folder = cached_encoder(context.cache_dir, name, key, train, context.retrain)
    result = embed_and_score(encoder, benchmark, context)
    result.train_seconds = seconds
    result.notes = {"checkpoint": str(folder), **notes}
    return result


def embed_and_score(encoder, benchmark, context) -> MethodResult:
    """Returns cosine scores of a trained encoder, timing the query side (embed + score)."""
    import torch

    from model.encoder import embed_numpy

    torch.set_num_threads(context.threads)
    cads = embed_numpy(
        encoder, benchmark.cad_occupancy, benchmark.cad_scale, batch_size=context.batch_size,
        device="cpu",
    )
    t0 = time.perf_counter()
    queries = embed_numpy(
        encoder, benchmark.query_occupancy, benchmark.query_scale, batch_size=context.batch_size,
        device="cpu",
    )
    scores = cosine_scores(queries, cads)
    dt = time.perf_counter() - t0
    return MethodResult(scores=scores, seconds_per_query=dt / max(benchmark.num_queries, 1))


def as_tensors(occupancy: np.ndarray, scale: np.ndarray):
    """Returns float32 torch tensors (B, R, R, R) and (B, 3) of a numpy batch."""
    import torch

    return (
        torch.from_numpy(np.ascontiguousarray(occupancy, dtype=np.float32)),
        torch.from_numpy(np.ascontiguousarray(scale, dtype=np.float32)),
    )
