"""The weakly-supervised variants of the ablation table, trained with ``model.train``.

Each variant is the project's own training loop (``model.train.train``) with one objective of
``model.objectives`` and the proxy P of the train split: triplet loss with proxy positives,
embedding MSE to P, top-k with k = 1, top-k with k = 5 on geometric-only / perceptual-only /
combined P. Training data is ``model.data.TrainingScans`` (no associations) — exactly the
path ``cadret train`` uses — for exactly ``context.steps`` optimiser steps of the fast
architecture, on proxy-neighbour batches (``context.train_neighbours``) where the loss reads
them; the trained encoders are cached like the other baselines.
"""

from __future__ import annotations

import math

from cadret.digest import sha256_file
from evaluation.baselines.base import MethodResult
from evaluation.baselines.training import (
    FAST_ARCH,
    ids_digest,
    key_parts,
    trained_result,
)

_PROXY_MEMO: dict[str, dict] = {}


def proxy_cache(benchmark, context):
    """Returns the proxy cache: ``context.proxy_cache``, else ``<scans>/proxy`` (the training
    pipeline's default) when writable, else ``<cache>/proxy``."""
    import os

    from model.proxy import ProxyCache

    if context.proxy_cache is not None:
        return ProxyCache(context.proxy_cache)
    root = benchmark.scans_dir / "proxy"
    if os.access(benchmark.scans_dir, os.W_OK) or os.access(root, os.W_OK):
        return ProxyCache(root)
    return ProxyCache(context.cache_dir / "proxy")


def train_proxy(benchmark, context, scans, database) -> dict:
    """Returns {source: (N, C) P} of the train split against the database (cached on disk)."""
    from model.proxy import ProxyConfig
    from model.proxy.similarity import SOURCES, combine

    key = f"{sha256_file(benchmark.train_crop_file)}-{len(scans)}-{ids_digest(benchmark.cad_ids)}"
    if key not in _PROXY_MEMO:
        config = ProxyConfig()
        full = context.train_subset == 0
        # the full split shares `cadret train`'s cache entry (<scans>/proxy, "P-train"): the
        # matrix `cadret train` computed is reused (entries are keyed by content, never stale)
        comps = proxy_cache(benchmark, context).components(
            scans.proxy_objects(), database.proxy_objects(), config,
            name="P-train" if full else f"P-train-subset{len(scans)}-s{context.seed}",
        )
        _PROXY_MEMO.clear()
        _PROXY_MEMO[key] = {s: combine(comps, config, s) for s in SOURCES}
    return _PROXY_MEMO[key]


def score_objective(benchmark, context, objective: str, name: str) -> MethodResult:
    """Trains (or loads) the encoder of one objective and retrieves with it."""
    import numpy as np

    from model.data import CadDatabase, read_training_scans
    from model.encoder import EncoderConfig
    from model.train import TrainConfig, train

    scans = read_training_scans(benchmark.scans_dir, "train")
    if 0 < context.train_subset < len(scans):
        # a seeded subset bounds the proxy's cost (rendering every crop) on 2 cores
        rows = np.sort(np.random.default_rng(context.seed).choice(len(scans), context.train_subset, replace=False))
        scans = scans.subset(rows)
    batch = min(context.train_batch, len(scans))
    epochs = max(1, math.ceil(context.steps / max(len(scans) // batch, 1)))
    # a split larger than one short epoch: train on a seeded subset of steps * batch crops, so
    # the budget is `steps` optimiser steps whatever the split size (the proxy rows are sliced)
    epoch_rows = None
    if len(scans) > context.steps * batch:
        epoch_rows = np.sort(np.random.default_rng(context.seed + 1).choice(
            len(scans), context.steps * batch, replace=False))
    from model.objectives import make_objective

    neighbours = context.train_neighbours if make_objective(objective).reads_neighbours else 0
    config = TrainConfig(
        batch_size=batch, epochs=epochs, seed=context.seed, device="cpu", objective=objective,
        threads=context.threads, val_every=epochs, max_steps=context.steps, neighbours=neighbours,
    )
    key = key_parts(name, benchmark, context, objective=objective, epochs=epochs, batch=batch,
                    train_subset=len(scans), max_steps=context.steps, neighbours=neighbours)

    def run():
        database = CadDatabase(
            ids=list(benchmark.cad_ids), categories=np.asarray(benchmark.cad_categories),
            occupancy=benchmark.cad_occupancy, scale=benchmark.cad_scale,
        )
        proxy = train_proxy(benchmark, context, scans, database)
        train_scans = scans
        if epoch_rows is not None:
            train_scans = scans.subset(epoch_rows)
            proxy = {s: p[epoch_rows] for s, p in proxy.items()}
        result = train(
            train_scans, database, proxy, config,
            encoder_config=EncoderConfig(FAST_ARCH, resolution=benchmark.resolution), progress=False,
        )
        return result.encoder

    if epoch_rows is not None:
        key["epoch_rows"] = len(epoch_rows)
    notes = {"objective": objective, "epochs": epochs, "steps": context.steps, "neighbours": neighbours,
             "train_objects": len(scans),
             "supervision": "weak (proxy similarity only)"}
    return trained_result(benchmark, context, name, key, run, notes)


def score_triplet(benchmark, context) -> MethodResult:
    """Triplet loss with the proxy top-1 CAD as positive."""
    return score_objective(benchmark, context, "triplet", "triplet_proxy")


def score_mse(benchmark, context) -> MethodResult:
    """Embedding MSE: in-batch cosines regressed onto P."""
    return score_objective(benchmark, context, "mse", "embedding_mse")


def score_topk1(benchmark, context) -> MethodResult:
    """Top-k loss with k = 1, combined P."""
    return score_objective(benchmark, context, "topk1", "topk1")


def score_topk5_geo(benchmark, context) -> MethodResult:
    """Top-k loss with k = 5 on the geometric proxy alone."""
    return score_objective(benchmark, context, "topk-geometric", "topk5_geo")


def score_topk5_percep(benchmark, context) -> MethodResult:
    """Top-k loss with k = 5 on the perceptual proxy alone."""
    return score_objective(benchmark, context, "topk-perceptual", "topk5_percep")


def score_topk5(benchmark, context) -> MethodResult:
    """Top-k loss with k = 5 on the combined proxy, same short budget as the other ablations."""
    return score_objective(benchmark, context, "topk", "topk5")
