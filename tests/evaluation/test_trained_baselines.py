"""Trained baselines on the tiny benchmark: they train, cache, and only one reads train GT."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from evaluation.baselines.base import Context
from evaluation.benchmark import check_inputs, load_benchmark
from evaluation.runner import run

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def setup(tiny_benchmark, tmp_path_factory):
    from model.checkpoint import save_checkpoint
    from model.encoder import Encoder, EncoderConfig

    cads, scans = tiny_benchmark
    root = tmp_path_factory.mktemp("trained")
    torch.manual_seed(0)
    ckpt = root / "ckpt"
    save_checkpoint(ckpt, Encoder(EncoderConfig("fast")), {"objective": "untrained"})
    bench = load_benchmark(check_inputs(cads, scans), root / "cache")
    return bench, Context(seed=0, cache_dir=root / "cache", checkpoint=ckpt, steps=2, train_batch=16), root


def test_train_cache_and_rerun(setup):
    bench, ctx, _ = setup
    names = ["cnn_class", "supervised_triplet", "topk1", "ours"]
    first = run(bench, names, ctx, log=lambda _: None)
    assert first["cnn_class"]["train_seconds"] > 0
    assert first["ours"]["train_seconds"] == 0  # the checkpoint under evaluation is not trained here
    second = run(bench, names[:3], ctx, log=lambda _: None)
    for name in names[:3]:
        assert second[name]["train_seconds"] == 0.0, name  # loaded from the cache
        assert second[name]["metrics"] == first[name]["metrics"]
        assert (second[name]["_top5"] == first[name]["_top5"]).all()


def test_trained_baselines_augment_with_the_methods_shift(setup, monkeypatch):
    import model.train
    from evaluation.baselines import classification, supervised_triplet
    from evaluation.baselines.training import MAX_SHIFT

    bench, ctx, _ = setup
    calls = []
    zero_filled = model.train.random_shift

    def spy(grids, rng, max_shift):
        calls.append(max_shift)
        return zero_filled(grids, rng, max_shift)

    monkeypatch.setattr(model.train, "random_shift", spy)
    train = bench.load_split("train")
    for module in (classification, supervised_triplet):
        calls.clear()
        module._train(bench, ctx, train)
        assert calls == [MAX_SHIFT] * ctx.steps, module.__name__


def test_only_the_supervised_baseline_needs_train_ground_truth(setup, tmp_path):
    bench, ctx, _ = setup
    scans = tmp_path / "scans"
    shutil.copytree(bench.scans_dir, scans)
    gt = json.loads((scans / "evaluation.json").read_text())
    gt["objects"] = {k: v for k, v in gt["objects"].items() if v["split"] != "train"}
    (scans / "evaluation.json").write_text(json.dumps(gt))
    b2 = load_benchmark(check_inputs(bench.cads_dir, scans), ctx.cache_dir)
    ctx2 = Context(seed=1, cache_dir=tmp_path / "cache", steps=2, train_batch=16)
    out = run(b2, ["cnn_class", "topk1"], ctx2, log=lambda _: None)  # no train GT needed
    assert np.isfinite(out["topk1"]["metrics"]["mrr"])
    with pytest.raises(ValueError, match="have no ground truth"):
        run(b2, ["supervised_triplet"], ctx2, log=lambda _: None)


def test_weak_ablations_train_exactly_the_steps_on_the_batches_asked(setup, monkeypatch):
    """Every ablation row gets the same budget (``steps`` optimiser steps) and, with
    ``train_neighbours``, the shipped recipe's proxy-neighbour batches where its loss reads them."""
    import dataclasses

    import model.train
    from model.checkpoint import load_checkpoint

    bench, ctx, _ = setup
    seen = []
    real_batch = model.train._batch

    def spy(scans, database, similarity, positives, rows, *args, **kwargs):
        seen.append(positives.ndim)
        return real_batch(scans, database, similarity, positives, rows, *args, **kwargs)

    monkeypatch.setattr(model.train, "_batch", spy)
    ctx = dataclasses.replace(ctx, steps=3, train_neighbours=2, cache_dir=ctx.cache_dir / "neighbours")
    out = run(bench, ["embedding_mse", "triplet_proxy"], ctx, log=lambda _: None)
    assert seen == [2] * 3 + [1] * 3  # MSE on top-2 batches, the triplet loss on top-1 ones
    for name, m in (("embedding_mse", 2), ("triplet_proxy", 0)):
        record = load_checkpoint(out[name]["notes"]["checkpoint"]).record
        assert record["max_steps"] == 3 and record["neighbours"] == m, name
