"""`cadret evaluate` (paper tables on the synthetic benchmark) and `cadret evaluate-real`.

Light module: heavy imports happen inside the command functions.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from cadret.paths import default_cache_dir


def default_cache() -> Path:
    """Returns the evaluation cache folder, ``evaluation`` under ``cadret.paths.default_cache_dir()``."""
    return default_cache_dir() / "evaluation"


def _methods(value: str) -> list[str]:
    return [v for v in value.replace(",", " ").split() if v]


def register(subparsers) -> None:
    """Adds the `evaluate` and `evaluate-real` verbs."""
    p = subparsers.add_parser(
        "evaluate",
        help="paper metrics of every method on a benchmark's test split",
        description=(
            "Runs the learned checkpoint, the baselines and the ablations on the test split of "
            "--scans against the CAD database --cads; writes a JSON document (a `metrics` object "
            "per method) and optionally markdown tables in the paper's layout and PNG pictures."
        ),
    )
    p.add_argument("--checkpoint", type=Path, help="checkpoint folder of the method under evaluation (`ours`)")
    p.add_argument("--cads", type=Path, required=True, help="CAD database folder (ShapeNet layout)")
    p.add_argument("--scans", type=Path, required=True, help="scans folder (crops/, evaluation.json, splits.json)")
    p.add_argument("--protocol", choices=("seen", "unseen"), help="expected protocol (checked against splits.json)")
    p.add_argument("--boxes", choices=("gt", "predicted"),
                   help="expected box kind (checked against the scans' manifest.json)")
    p.add_argument("--methods", type=_methods, help="methods to run (comma/space separated); default: all")
    p.add_argument("--json", type=Path, required=True, help="output JSON file")
    p.add_argument("--update", action="store_true",
                   help="--json is an earlier run on the same benchmark: replace only the methods run now "
                   "(e.g. the served pipeline's rows after a serving change) and keep the others")
    p.add_argument("--markdown", type=Path, help="output markdown file")
    p.add_argument("--figures", type=Path, help="folder for retrieval pictures (PNG)")
    p.add_argument("--figure-methods", type=_methods, default=["ours", "supervised_triplet"],
                   help="methods drawn in the pictures")
    p.add_argument("--figure-queries", type=int, default=6, help="queries per picture")
    p.add_argument("--cache", type=Path, default=None, help="cache folder (default: $CADRET_CACHE_DIR/evaluation)")
    p.add_argument("--voxel-cache", type=Path, default=None,
                   help="CAD voxel cache (default $CADRET_CACHE_DIR/voxels, shared with `cadret train`)")
    p.add_argument("--proxy-cache", type=Path, default=None,
                   help="proxy cache (default <scans>/proxy, as `cadret train`)")
    p.add_argument("--steps", type=int, default=150, help="training steps of each trained baseline")
    p.add_argument("--train-batch", type=int, default=32, help="batch size of the trained baselines")
    p.add_argument("--train-neighbours", type=int, default=0,
                   help="proxy-neighbour batches (top-m CADs per scan) for the weakly-supervised ablations "
                        "that can read them (top-k, MSE); 0: the paper's top-1 batch")
    p.add_argument("--train-subset", type=int, default=0,
                   help="0: whole train split for the weak ablations (reuses `cadret train`'s proxy "
                        "cache); N: a seeded subset of N crops")
    p.add_argument("--max-queries", type=int, default=None, help="evaluate a seeded subset of the test queries")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--retrain", action="store_true", help="ignore cached baseline checkpoints")
    p.set_defaults(func=run_evaluate)

    r = subparsers.add_parser(
        "evaluate-real",
        help="retrieve for the real ScanNet scene's instances; category agreement + pictures",
    )
    who = r.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", type=Path, help="the learned method (served pipeline)")
    who.add_argument("--teacher", choices=("combined", "geometric", "perceptual"),
                     help="rank by the brute-force proxy of this source instead (the student's teacher)")
    r.add_argument("--proxy-cache", type=Path, default=None,
                   help="with --teacher: cache folder of the CADs' perceptual features")
    r.add_argument("--teacher-shells", action="store_true",
                   help="with --teacher: F_geo against the CADs' surface shells instead of their solids")
    r.add_argument("--crop", choices=("box", "instance"), default="box",
                   help="box: every surface in the instance box (default); instance: the instance's own faces")
    r.add_argument("--cads", type=Path, required=True, help="default CAD database folder")
    r.add_argument("--realdata", type=Path, default=None,
                   help="shared real-data folder (default: ../shared/realdata from the repository)")
    r.add_argument("--json", type=Path, required=True)
    r.add_argument("--markdown", type=Path)
    r.add_argument("--figures", type=Path)
    r.add_argument("--voxel-cache", type=Path, default=None)
    r.add_argument("--heading-search", type=int, choices=(1, 2, 4), default=4,
                   help="box headings tried per instance (the service's default 4)")
    r.add_argument("--rerank", type=int, default=None,
                   help="candidates re-ranked (default: the service's; 0: the learned embedding alone)")
    r.add_argument("--box-search", type=int, choices=(1, 4), default=1,
                   help="boxes each heading is re-ranked in (default 1: the box as given; 4: also 6%% tighter along X, Z, both)")
    r.add_argument("--graded-depth", type=int, default=50,
                   help="ranked CADs per instance behind the graded figures (MRR, category shares; default 50)")
    r.add_argument("--excess", type=float, default=None,
                   help="re-ranking: weight of the crop's voxels no CAD surface explains in the overlap's union "
                   "(default: the service's; 1: the IoU)")
    r.add_argument("--floor-layers", type=int, default=None,
                   help="re-ranking: bottom voxel layers the overlap leaves out on both sides (default: the service's; "
                   "0: every layer)")
    r.add_argument("--cosine-weight", type=float, default=None,
                   help="share of the cosine in a re-ranked score (default: the service's)")
    r.add_argument("--size-tau", type=float, default=None,
                   help="re-ranking: width of the real-size agreement of box and CAD (default: the service's; "
                   "0: sizes not compared)")
    r.add_argument("--size-prior", type=float, default=None,
                   help="re-ranking: weight of the real-size agreement in choosing the re-ranked candidates "
                   "(default: the service's; 0: by cosine alone)")
    r.add_argument("--heading-by", choices=("score", "cosine"), default="score",
                   help="each CAD's heading by its re-rank score (the service) or by cosine")
    r.add_argument("--threads", type=int, default=2)
    r.set_defaults(func=run_realcheck)

    c = subparsers.add_parser(
        "calibrate",
        help="fit the served confidence of a checkpoint on a validation split",
        description=(
            "Runs the served pipeline (4 headings, re-ranking) on the validation crops of --scans, "
            "fits a monotone map from the top match's re-rank geometry to how often its category "
            "is right, and writes it as calibration.json into the checkpoint folder; the service "
            "then reports it as each object's confidence."
        ),
    )
    c.add_argument("--checkpoint", type=Path, required=True, help="checkpoint folder (written into)")
    c.add_argument("--cads", type=Path, required=True, help="CAD database folder")
    c.add_argument("--scans", type=Path, required=True, help="scans folder with a val split")
    c.add_argument("--split", default="val", choices=("val", "train"),
                   help="crops to fit on (train: only for scans the checkpoint was not trained on)")
    c.add_argument("--voxel-cache", type=Path, default=None, help="CAD voxel cache")
    c.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    c.set_defaults(func=run_calibrate)


def command_line(args: argparse.Namespace) -> str:
    """Returns the `cadret evaluate` command line equivalent to parsed arguments."""
    parts = ["cadret", "evaluate"]
    for name in ("checkpoint", "cads", "scans", "protocol", "boxes"):
        value = getattr(args, name)
        if value is not None:
            parts += [f"--{name}", str(value)]
    if args.methods:
        parts += ["--methods", ",".join(args.methods)]
    for name, default in (("steps", 150), ("train_batch", 32), ("train_subset", 0), ("train_neighbours", 0),
                          ("max_queries", None), ("seed", 0)):
        value = getattr(args, name)
        if value != default:
            parts += [f"--{name.replace('_', '-')}", str(value)]
    parts += ["--json", str(args.json)] + (["--update"] if getattr(args, "update", False) else [])
    if args.markdown:
        parts += ["--markdown", str(args.markdown)]
    return shlex.join(parts)


SAME_BENCHMARK = ("protocol", "boxes", "num_queries", "num_cads", "scans", "cads", "checkpoint", "seed")
"""Run facts an ``--update`` must share with the run it updates."""

SAME_INPUTS = ("scans", "cads", "checkpoint", "seed")
"""The part of them known from the arguments alone, compared before any work."""


def check_same_benchmark(earlier: dict, now: dict, keys: tuple[str, ...] = SAME_BENCHMARK) -> None:
    """Raises ``ValueError`` naming each of ``keys`` in which the two runs' facts differ."""
    differ = [k for k in keys if earlier.get(k) != now.get(k)]
    if differ:
        raise ValueError("`--update`: the earlier run differs in " + ", ".join(
            f"{k} ({earlier.get(k)!r} against {now.get(k)!r})" for k in differ))


def read_earlier_run(path: Path) -> dict:
    """Returns the run JSON ``--update`` merges into; ``ValueError`` when it is missing or not one."""
    import json

    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"`--update`: {path} does not exist (run without --update first)") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"`--update`: {path} is not JSON ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("methods"), dict):
        raise ValueError(f"`--update`: {path} is not a `cadret evaluate` run (no `methods`)")
    return doc


def merge_runs(earlier: dict, now: dict) -> dict:
    """Returns ``earlier`` with the methods of ``now`` replaced or added (in ``earlier``'s order)
    and each update's command listed under ``updates``; the other run facts stay ``earlier``'s,
    whose command trained the rows kept."""
    from evaluation.report import speed_summary

    check_same_benchmark(earlier, now)
    methods = {**earlier["methods"], **now["methods"]}
    updates = list(earlier.get("updates", [])) + [{"methods": list(now["methods"]), "command": now["command"]}]
    facts = {k: v for k, v in earlier.items() if k not in ("methods", "speed", "updates")}
    return {**facts, "updates": updates, "methods": methods, "speed": speed_summary(methods)}


def run_evaluate(args: argparse.Namespace) -> int:
    """Validates every input, then runs the methods and writes the reports."""
    import json
    import sys
    import time

    from cadret.atomic import write_text_atomic
    from evaluation.baselines.base import Context
    from evaluation.baselines.learned import check_checkpoint
    from evaluation.benchmark import check_inputs, load_benchmark, subset_queries
    from evaluation.report import build_document, markdown
    from evaluation.runner import resolve_methods, run

    for name in ("train_subset", "train_neighbours"):
        if getattr(args, name) < 0:
            raise ValueError(f"`--{name.replace('_', '-')}` must be >= 0, got {getattr(args, name)}")
    for name in ("steps", "train_batch", "threads", "figure_queries"):
        if getattr(args, name) < 1:
            raise ValueError(f"`--{name.replace('_', '-')}` must be >= 1, got {getattr(args, name)}")
    if args.max_queries is not None and args.max_queries < 1:
        raise ValueError(f"`--max-queries` must be >= 1, got {args.max_queries}")
    # every check that needs no heavy work comes first
    names = resolve_methods(args.methods, args.checkpoint is not None)
    earlier = read_earlier_run(args.json) if args.update else None
    if earlier is not None:
        check_same_benchmark(earlier, {"scans": str(args.scans), "cads": str(args.cads), "seed": args.seed,
                                       "checkpoint": None if args.checkpoint is None else str(args.checkpoint)},
                             SAME_INPUTS)
    checked = check_inputs(args.cads, args.scans, args.protocol, args.boxes)
    if args.checkpoint is not None:
        check_checkpoint(args.checkpoint, checked.resolution)
    cache = args.cache or default_cache()

    import torch

    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    bench = load_benchmark(checked, args.voxel_cache, progress=sys.stderr.isatty())
    if args.max_queries is not None:
        bench = subset_queries(bench, args.max_queries, args.seed)
    print(f"benchmark: {bench.num_queries} test queries, {bench.num_cads} CADs "
          f"({bench.protocol}, {bench.boxes} boxes), loaded in {time.perf_counter() - t0:.0f} s",
          file=sys.stderr)
    context = Context(
        seed=args.seed, cache_dir=cache, checkpoint=args.checkpoint, steps=args.steps,
        train_batch=args.train_batch, train_subset=args.train_subset, train_neighbours=args.train_neighbours,
        threads=args.threads, retrain=args.retrain, proxy_cache=args.proxy_cache,
    )
    results = run(bench, names, context)
    meta = {
        "protocol": bench.protocol, "boxes": bench.boxes, "command": command_line(args),
        "num_queries": bench.num_queries, "num_cads": bench.num_cads, "scans": str(args.scans),
        "cads": str(args.cads), "checkpoint": None if args.checkpoint is None else str(args.checkpoint),
        "threads": args.threads, "seed": args.seed, "steps": args.steps, "train_batch": args.train_batch,
        "train_neighbours": args.train_neighbours,
    }
    doc = build_document(results, meta)
    if earlier is not None:
        doc = merge_runs(earlier, doc)
    write_text_atomic(args.json, json.dumps(doc, indent=1, sort_keys=False) + "\n")
    if args.markdown:
        write_text_atomic(args.markdown, markdown(doc))
    if args.figures:
        from evaluation.figures import benchmark_figure, pick_queries

        picks = pick_queries(bench, args.figure_queries, args.seed)
        for name in args.figure_methods:
            if name in results:
                path = Path(args.figures) / f"{bench.protocol}_{bench.boxes}_{name}.png"
                benchmark_figure(path, bench, results[name]["_top5"], picks,
                                 f"{results[name]['label']} - {bench.protocol} classes, {bench.boxes} boxes")
                print(f"figure: {path}", file=sys.stderr)
    best = max(results, key=lambda n: results[n]["metrics"]["top1"])
    print(f"evaluate: {len(results)} methods on {bench.num_queries} queries in "
          f"{time.perf_counter() - t0:.0f} s; best top1 {results[best]['metrics']['top1']:.3f} ({best}); "
          f"wrote {args.json}")
    return 0


def run_realcheck(args: argparse.Namespace) -> int:
    """Runs the real-data check (evaluation.realcheck)."""
    from evaluation.realcheck import run_cli

    return run_cli(args)


def run_calibrate(args: argparse.Namespace) -> int:
    """`cadret calibrate`: fits and writes the checkpoint's calibration.json."""
    import sys

    import torch

    from evaluation.baselines.base import Context
    from evaluation.baselines.learned import check_checkpoint
    from evaluation.baselines.rerank import pipeline_scores
    from evaluation.benchmark import check_inputs, load_benchmark, split_benchmark
    from evaluation.calibration import fit_calibration
    from index.rerank import RERANK
    from model.checkpoint import load_checkpoint
    from readers.calibration import write_calibration

    checked = check_inputs(args.cads, args.scans)
    check_checkpoint(args.checkpoint, checked.resolution)
    torch.set_num_threads(args.threads)
    bench = split_benchmark(load_benchmark(checked, args.voxel_cache), args.split)
    encoder = load_checkpoint(args.checkpoint).encoder.eval()
    result = pipeline_scores(encoder, bench, Context(threads=args.threads), headings=4, rerank=RERANK)
    top = result.scores.argmax(axis=1)
    correct = bench.cad_categories[top] == bench.query_categories
    command = shlex.join(["cadret", "calibrate", "--checkpoint", str(args.checkpoint), "--cads", str(args.cads),
                          "--scans", str(args.scans), "--split", args.split])
    calibration = fit_calibration(result.extra["top_geometry"], correct, command=command, split=args.split)
    path = write_calibration(args.checkpoint, calibration)
    print(f"calibrate: {bench.num_queries} {args.split} queries, top-1 category right {correct.mean():.3f}; "
          f"wrote {path}", file=sys.stdout)
    for row in calibration.reliability:
        acc = "-" if row["accuracy"] is None else f"{row['accuracy']:.2f}"
        prec = "-" if row["precision_at_threshold"] is None else f"{row['precision_at_threshold']:.2f}"
        print(f"  confidence [{row['bin'][0]:.1f}, {row['bin'][1]:.1f}): {row['queries']:>4} queries, right {acc}; "
              f">= {row['threshold']:.1f}: kept {row['kept']:.2f}, precision {prec}")
    return 0
