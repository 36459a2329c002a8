"""`cadret synth scans` and `cadret synth predicted`: the scan simulator's command line (light to import)."""

from __future__ import annotations

import argparse

# the names of `presets.PRESETS` and `repredict.FITTED_BOTTOMS`, here so that parsing the command
# line does not import the simulator (a test keeps them equal)
PRESET_NAMES = ("tiny", "default", "cluttered", "holes", "coarse")
FITTED_BOTTOMS = ("floor", "points")


def register_scans(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Adds the `scans` verb to the `cadret synth` sub-parsers and returns its parser."""
    p = sub.add_parser(
        "scans",
        help="simulate RGB-D scans of furnished rooms (ScanNet/Scan2CAD layout + crops)",
        description="Simulates furnished rooms scanned by a noisy depth camera, fused by TSDF, "
                    "with Scan2CAD-format ground truth and per-split object crops.",
    )
    p.add_argument("--cads", required=True, help="CAD database folder (ShapeNet v1/v2 layout)")
    p.add_argument("--out", required=True, help="output folder (must not exist or be empty)")
    p.add_argument("--scenes", type=int, default=None, help="number of scenes (default: the preset's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--protocol", choices=("seen", "unseen"), default="seen")
    p.add_argument("--boxes", choices=("gt", "predicted"), default="gt",
                   help="crop with ground-truth boxes or detector-like perturbed boxes")
    p.add_argument("--preset", choices=PRESET_NAMES, default="default",
                   help="tiny: seconds; default: the shipped data; cluttered: default + denser furniture "
                        "and clutter; holes: default + materials the sensor cannot read; coarse: default "
                        "fused in 4 cm voxels (docs/SCANS.md, Sim-to-real)")
    p.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    p.add_argument("--sources", default=None, metavar="DIR",
                   help="scan these models (a ShapeNet-layout folder, e.g. real ShapeNet models): "
                        "scenes hold only its categories, every object an altered model of it; "
                        "put them in --cads too so that the ground truth can name them")
    p.set_defaults(func=_run)
    return p


def _run(args: argparse.Namespace) -> int:
    import sys

    from synth.scans.simulate import run_scans

    manifest = run_scans(args.cads, args.out, scenes=args.scenes, seed=args.seed,
                         protocol=args.protocol, boxes=args.boxes, preset=args.preset,
                         workers=args.workers, progress=sys.stderr.isatty(), sources=args.sources)
    objs = manifest["objects"]
    t = manifest["_timing_s"]
    print(f"synth scans: {manifest['scenes']} scenes, objects train/val/test = "
          f"{objs['train']}/{objs['val']}/{objs['test']} ({manifest['protocol']} protocol, "
          f"{manifest['boxes']} boxes) in {t['total']:.1f} s -> {args.out}")
    return 0


def register_predicted(sub: argparse._SubParsersAction) -> None:
    """Adds `cadret synth predicted` (predicted-box crops for an existing scans folder)."""
    p = sub.add_parser(
        "predicted", help="predicted-box crops for an existing scans folder (no re-simulation)",
        description="Writes a new scans folder whose test crops are cut again from the source's "
                    "fused meshes in detector-like perturbed boxes; train/val crops and ground "
                    "truth are copied unchanged. For `cadret evaluate --boxes predicted`.")
    p.add_argument("--scans", required=True, help="source scans folder (ground-truth boxes)")
    p.add_argument("--out", required=True, help="output folder (must be absent or empty)")
    p.add_argument("--seed", type=int, default=0, help="seed of the box perturbations (default 0)")
    p.add_argument("--splits", nargs="+", choices=("train", "val", "test"), default=["test"],
                   help="splits to re-crop in predicted boxes (default: test)")
    p.add_argument("--link", action="store_true", help="hard-link the unchanged files instead of copying")
    p.add_argument("--workers", type=int, default=1, help="processes (default 1; output identical)")
    p.add_argument("--mask-outside", choices=("nearest", "unobserved"), default="nearest",
                   help="mask voxels beyond the source crop grid: nearest source voxel (default) "
                        "or unobserved (docs/SCANS.md)")
    p.add_argument("--boxes", choices=("detector", "fitted"), default="detector",
                   help="detector: the ground truth perturbed as a detector predicts it (default); "
                        "fitted: the minimal-area box of the object's observed points, as the "
                        "service fits a point query's box")
    p.add_argument("--fitted-heading", choices=("nearest", "canonical"), default="canonical",
                   help="with --boxes fitted: the fit's canonical heading, front unknown as in a real "
                        "query (default), or its quarter turn nearest the ground truth's (training)")
    p.add_argument("--fitted-bottom", choices=FITTED_BOTTOMS, default="floor",
                   help="with --boxes fitted: a box within 10 cm of the floor reaches down to it, as a "
                        "real segment of an object on the floor does (default), or the points' own "
                        "bottom (the fitted boxes before 2026-12-25)")
    p.set_defaults(func=_run_predicted)


def _run_predicted(args: argparse.Namespace) -> int:
    import sys

    from synth.scans.repredict import repredict_scans

    m = repredict_scans(args.scans, args.out, seed=args.seed, splits=args.splits, link=args.link,
                        workers=args.workers, mask_outside=args.mask_outside,
                        progress=sys.stderr.isatty(), boxes=args.boxes, heading=args.fitted_heading,
                        bottom=args.fitted_bottom)
    counts = ", ".join(f"{s} {v['objects']}" for s, v in m["predicted"]["stats"].items())
    print(f"synth predicted: re-cropped {counts} objects in {args.boxes} boxes (seed {args.seed}) "
          f"in {m['_timing_s']['total']:.1f} s -> {args.out}")
    return 0
