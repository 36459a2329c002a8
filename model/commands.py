"""`cadret proxy` and `cadret train` (light module: heavy imports happen inside the commands)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path


def _add_data_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cads", required=True, type=Path, help="CAD database folder (ShapeNet layout)")
    p.add_argument("--scans", required=True, type=Path, help="scan folder (crops/, evaluation.json)")
    p.add_argument("--voxel-cache", type=Path, default=None,
                   help="CAD voxel cache folder (default $CADRET_CACHE_DIR/voxels or ~/.cache/cadret/voxels)")
    p.add_argument("--descriptor", choices=("pooled", "vgg", "none"), default="pooled",
                   help="F_percep image descriptor (default pooled, measured: docs/PROXY.md)")
    p.add_argument("--vgg-weights", default=None,
                   help="torchvision-format VGG-19 state dict file (implies --descriptor vgg)")
    p.add_argument("--scale-tau", type=float, default=None,
                   help="multiply F_geo by exp(-|scale_scan - scale_cad|^2 / tau^2) (default off)")
    p.add_argument("--proxy-weights", type=float, nargs=2, default=(0.7, 0.3), metavar=("PERCEP", "GEO"),
                   help="weights of F_percep and F_geo in the combined proxy (default the paper's 0.7 0.3)")
    p.add_argument("--threads", type=int, default=2, help="torch / BLAS threads (default 2)")


def register(subparsers) -> None:
    """Adds `proxy` and `train` to the `cadret` sub-commands."""
    p = subparsers.add_parser("proxy", help="precompute the proxy similarity P of scans x CADs",
                              description="Renders, describes and compares every scan crop of the "
                              "given splits with every CAD; caches features and P on disk.")
    _add_data_args(p)
    p.add_argument("--out", type=Path, default=None, help="cache folder (default <scans>/proxy)")
    p.add_argument("--splits", nargs="+", default=["train", "val"], help="crop splits (default train val)")
    p.set_defaults(func=run_proxy)

    t = subparsers.add_parser("train", help="train the encoder with weak supervision",
                              description="Weakly-supervised training (METHOD.md 5.1); writes a "
                              "checkpoint folder with config, weights, record.json and curves.png.")
    _add_data_args(t)
    t.add_argument("--out", type=Path, default=None, help="checkpoint folder (default: the --resume folder)")
    t.add_argument("--resume", type=Path, default=None,
                   help="continue the run saved in this checkpoint folder exactly (its training_state.pt); "
                   "give the same data and training options, only --epochs/--max-steps/--val-every/--threads/--device may change")
    t.add_argument("--proxy-cache", type=Path, default=None, help="proxy cache (default <scans>/proxy)")
    t.add_argument("--arch", choices=("fast", "wide", "paper"), default="fast",
                   help="encoder architecture (wide: the fast network with 1.5x the channels)")
    t.add_argument("--embed-dim", type=int, default=128, help="size of the embedding (the index's dimension)")
    t.add_argument("--epochs", type=int, default=10)
    t.add_argument("--batch-size", type=int, default=64)
    t.add_argument("--k", type=int, default=5)
    t.add_argument("--sigma", type=float, default=0.05)
    t.add_argument("--num-samples", type=int, default=1000)
    t.add_argument("--lr", type=float, default=3e-4)
    t.add_argument("--max-shift", type=int, default=2)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    t.add_argument("--val-every", type=int, default=1, help="validate every N epochs")
    t.add_argument("--neighbours", type=int, default=0,
                   help="each scan brings its proxy top-m CADs into the batch (0: top-1, the paper)")
    t.add_argument("--max-steps", type=int, default=None, help="stop after this many steps")
    t.add_argument("--thin", type=float, default=0.0,
                   help="drop each occupied voxel of a training scan with a probability up to this (0: off)")
    t.add_argument("--objective", default="topk",
                   help="topk (default), topk1, topk-geometric, topk-perceptual, triplet, mse, listwise")
    t.add_argument("--bank-every", type=int, default=0,
                   help="whole-database targets through a memory bank of CAD embeddings refreshed every N steps (0: in-batch, the paper)")
    t.add_argument("--bank-samples", type=int, default=100, help="perturbed top-k samples over the bank")
    t.add_argument("--mine", type=int, default=0,
                   help="each scan also brings the student's own current top-N CADs into the batch (0: off)")
    t.add_argument("--mine-every", type=int, default=20, help="steps between re-embeddings of the CADs for --mine")
    t.add_argument("--schedule", choices=("constant", "cosine"), default="constant",
                   help="learning rate: constant (the paper) or a cosine decay to 0 over the run")
    t.add_argument("--warmup", type=int, default=0, help="steps of linear learning-rate warm-up")
    t.add_argument("--flip", type=float, default=0.0,
                   help="probability per batch of mirroring its scans and CADs in X (the front kept)")
    t.add_argument("--partial", type=float, default=0.0,
                   help="probability per training scan of losing its back or bottom (a wall, the floor)")
    t.add_argument("--temperature", type=float, default=0.05, help="listwise: the student's softmax temperature")
    t.add_argument("--target-temperature", type=float, default=0.02, help="listwise: the proxy's softmax temperature")
    t.add_argument("--proxy-size-tau", type=float, default=0.0,
                   help="multiply the proxy by the agreement of each training scan's box size with each CAD's real "
                   "size, exp(-ln(d_scan / d_cad)^2 / tau^2) (0: off)")
    t.add_argument("--dropout", type=float, default=0.0,
                   help="probability of zeroing each feature before the encoder's head while training (0: off)")
    t.add_argument("--ema", type=float, default=0.0,
                   help="keep, validate and save a moving average of the weights with this decay (0: off)")
    t.add_argument("--refit-scans", type=Path, default=None,
                   help="the training scans re-cut in boxes fitted to their points (`cadret synth predicted "
                   "--boxes fitted --fitted-heading nearest --splits train val`), for --refit")
    t.add_argument("--refit", type=float, default=0.0,
                   help="probability per training scan of reading it in its --refit-scans box, with the proxy "
                   "of its own box (0: off)")
    t.add_argument("--views", type=float, default=0.0,
                   help="weight of the self-supervised term where partial views of the batch's CADs pick their "
                   "own CAD (0: off)")
    t.set_defaults(func=run_train)


def _proxy_config(args):
    from model.proxy import PerceptualConfig, ProxyConfig

    descriptor = "vgg" if args.vgg_weights else args.descriptor
    return ProxyConfig(perceptual=PerceptualConfig(descriptor=descriptor, vgg_weights=args.vgg_weights),
                       scale_tau=args.scale_tau, weight_percep=args.proxy_weights[0],
                       weight_geo=args.proxy_weights[1])


def _sized_proxy(proxy: dict, args, database, scans) -> dict:
    """The proxy sources times the real-size agreement of the training scans' boxes with the CADs."""
    import numpy as np

    from model.proxy.similarity import with_real_size
    from readers.crops import crop_path, read_crops
    from readers.shapenet import read_catalog, read_metric_extents_of

    if not args.proxy_size_tau > 0:
        raise SystemExit(f"cadret train: --proxy-size-tau must be > 0 (0: off), got {args.proxy_size_tau}")
    crops = read_crops(crop_path(args.scans, "train"))
    if list(crops.object_key) != list(scans.object_key):
        raise SystemExit("cadret train: the train crops changed while loading")
    entries = read_catalog(args.cads)
    if [e.cad_id for e in entries] != list(database.ids):
        raise SystemExit(f"cadret train: the catalog {args.cads} changed while loading")
    cad_sizes = np.linalg.norm(read_metric_extents_of(entries), axis=1)
    scan_sizes = np.linalg.norm(np.asarray(crops.box_extents, np.float64), axis=1)
    return {s: with_real_size(p, scan_sizes, cad_sizes, args.proxy_size_tau) for s, p in proxy.items()}


def _setup_threads(threads: int) -> None:
    import torch

    if threads < 1:
        raise ValueError(f"`--threads` must be >= 1, got {threads}")
    torch.set_num_threads(threads)


def _read_scans_manifest(scans: Path) -> dict:
    from readers.scans_manifest import manifest_path, read_manifest

    try:
        return read_manifest(manifest_path(scans))
    except (OSError, ValueError):
        return {}


def run_proxy(args) -> int:
    """Builds (or finds cached) F_geo / F_percep for each split; prints proxy retrieval on val."""
    import time

    from model.data import (
        ground_truth_rows,
        load_cad_database,
        read_ground_truth,
        read_training_scans,
    )
    from model.proxy import ProxyCache, combine
    from model.ranking import retrieval_accuracy

    _setup_threads(args.threads)
    config = _proxy_config(args)
    start = time.perf_counter()
    database = load_cad_database(args.cads, args.voxel_cache, progress=True)
    cache = ProxyCache(args.out or args.scans / "proxy")
    for split in args.splits:
        scans = read_training_scans(args.scans, split)
        comps = cache.components(scans.proxy_objects(), database.proxy_objects(), config,
                                 name=f"P-{split}", progress=True)
        line = f"{split}: {len(scans)} scans x {len(database)} CADs"
        if split != "train" and (args.scans / "evaluation.json").is_file():
            keep, gt = ground_truth_rows(scans.object_key, read_ground_truth(args.scans), database)
            for source in ("combined", "geometric", "perceptual"):
                acc = retrieval_accuracy(combine(comps, config, source)[keep], gt)
                line += f"; proxy {source} top1 {acc['top1']:.3f} top5 {acc['top5']:.3f}"
        print(line)
    print(f"proxy: {len(args.splits)} splits, descriptor {config.perceptual.descriptor}, "
          f"cache {cache.root} (hits {cache.hits}, misses {cache.misses}) in {time.perf_counter() - start:.1f} s")
    return 0


def _command_line(args) -> str:
    if Path(sys.argv[0]).name == "cadret" and len(sys.argv) > 1 and sys.argv[1] == "train":
        return shlex.join(["cadret", *sys.argv[1:]])
    parts = ["cadret", "train"]
    for key, value in sorted(vars(args).items()):
        if key in ("func", "command") or value is None:
            continue
        parts += [f"--{key.replace('_', '-')}", str(value)]
    return shlex.join(parts)


def run_train(args) -> int:
    """Trains on the train split (proxy supervision), validates on val, writes the checkpoint."""
    import time

    from model.checkpoint import load_training_state, save_checkpoint, save_training_state
    from model.data import load_cad_database, read_training_scans, read_validation
    from model.encoder import EncoderConfig
    from model.plotting import plot_curves
    from model.proxy import ProxyCache, combine
    from model.train import TrainConfig, train

    _setup_threads(args.threads)
    start = time.perf_counter()
    config = TrainConfig(
        batch_size=args.batch_size, k=args.k, sigma=args.sigma, num_samples=args.num_samples,
        lr=args.lr, epochs=args.epochs, max_shift=args.max_shift, seed=args.seed,
        device=args.device, val_every=args.val_every, objective=args.objective, threads=args.threads,
        neighbours=args.neighbours, max_steps=args.max_steps, thin=args.thin,
        bank_every=args.bank_every, bank_samples=args.bank_samples, mine=args.mine,
        mine_every=args.mine_every, schedule=args.schedule,
        warmup=args.warmup, flip=args.flip, partial=args.partial, temperature=args.temperature,
        target_temperature=args.target_temperature, ema=args.ema, refit=args.refit, views=args.views,
        dropout=args.dropout,
    )
    if args.refit and args.refit_scans is None:
        raise SystemExit("cadret train: --refit needs --refit-scans DIR")
    if args.out is None and args.resume is None:
        raise SystemExit("cadret train: give --out (or --resume DIR to continue a run in DIR)")
    resume = load_training_state(args.resume) if args.resume is not None else None
    proxy_config = _proxy_config(args)
    database = load_cad_database(args.cads, args.voxel_cache, progress=True)
    scans = read_training_scans(args.scans, "train")
    cache = ProxyCache(args.proxy_cache or args.scans / "proxy")
    comps = cache.components(scans.proxy_objects(), database.proxy_objects(), proxy_config,
                             name="P-train", progress=True)
    proxy = {s: combine(comps, proxy_config, s) for s in ("combined", "geometric", "perceptual")}
    if args.proxy_size_tau:
        proxy = _sized_proxy(proxy, args, database, scans)
    validation = None
    if (args.scans / "evaluation.json").is_file() and (args.scans / "crops" / "val.npz").is_file():
        validation = read_validation(args.scans, database, "val")
    out = Path(args.out if args.out is not None else args.resume)

    def checkpoint(encoder, metrics) -> None:  # a usable checkpoint after every validation
        save_checkpoint(out, encoder, {"partial": True, "val": metrics})

    refit = read_training_scans(args.refit_scans, "train") if args.refit else None
    result = train(scans, database, proxy, config, EncoderConfig(args.arch, embed_dim=args.embed_dim), validation=validation,
                   on_validation=checkpoint, resume=resume,
                   on_state=lambda state: save_training_state(out, state), refit=refit)
    record = dict(result.record)
    scans_manifest = _read_scans_manifest(args.scans)
    record.update(
        command=_command_line(args),
        data={"scans": str(args.scans), "cads": str(args.cads),
              "scans_seed": scans_manifest.get("seed"), "preset": scans_manifest.get("preset"),
              "protocol": scans_manifest.get("protocol"), "scenes": scans_manifest.get("scenes"),
              **({"refit_scans": str(args.refit_scans)} if args.refit else {})},
        proxy={"descriptor": proxy_config.perceptual.descriptor, "weights": [proxy_config.weight_percep,
               proxy_config.weight_geo], "scale_tau": proxy_config.scale_tau,
               **({"size_tau": args.proxy_size_tau} if args.proxy_size_tau else {})},
        total_seconds=round(time.perf_counter() - start, 1),
        history={key: result.history[key] for key in ("step", "loss", "val_epoch", "top1", "top5")},
    )
    save_checkpoint(out, result.encoder, record)
    save_training_state(out, result.state)  # after: saving a checkpoint replaces its folder
    plot_curves(record["history"], out / "curves.png", record=record)
    final = record.get("final_val", {})
    base = record.get("baselines", {})
    print(f"train: {record['steps']} steps, {config.epochs} epochs in {record['total_seconds']:.0f} s; "
          f"val top1 {final.get('top1', float('nan')):.3f} (untrained "
          f"{base.get('untrained', {}).get('top1', float('nan')):.3f}, random "
          f"{base.get('random', {}).get('top1', float('nan')):.3f}) -> {out}")
    return 0
