"""`cadret synth`: procedural CAD database, contact sheets, scan simulator (light to import).

Sub-commands: `cads`, `preview`, `report` and `realism` live here; `scans` and `predicted` in
``synth/scans/commands.py``.
"""

from __future__ import annotations

import argparse

from synth.scans.commands import FITTED_BOTTOMS, PRESET_NAMES, register_predicted, register_scans


def register(subparsers: argparse._SubParsersAction) -> None:
    """Adds the `synth` verb and its sub-commands to the `cadret` parser."""
    p = subparsers.add_parser("synth", help="synthetic data: CAD database, previews, scans",
                              description="Synthetic stand-ins for ShapeNet and ScanNet.")
    sub = p.add_subparsers(dest="synth_command", metavar="SUBCOMMAND")
    register_cads(sub)
    register_preview(sub)
    register_report(sub)
    register_realism(sub)
    register_scans(sub)
    register_predicted(sub)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def register_cads(sub: argparse._SubParsersAction) -> None:
    """Adds `cadret synth cads`."""
    p = sub.add_parser(
        "cads", help="write a procedural CAD database (ShapeNetCore v2 layout)",
        description="Writes N procedural furniture models in the ShapeNetCore v2 layout. Without "
                    "--categories, all 18 categories in Scan2CAD-like proportions. The default "
                    "database of the service: --count 3049 --seed 0.")
    p.add_argument("--out", required=True, help="output folder (must be absent or empty unless --force)")
    p.add_argument("--count", type=int, default=3049, help="number of models (default 3049)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--categories", nargs="+", default=None, metavar="CAT",
                   help="synset ids or names (default: all, in the default proportions)")
    p.add_argument("--workers", type=int, default=2, help="processes (default 2; output identical)")
    p.add_argument("--force", action="store_true", help="replace a non-empty output folder")
    p.set_defaults(func=_run_cads)


def _run_cads(args: argparse.Namespace) -> int:
    import sys

    from synth.cads.generate import generate_database

    cat = generate_database(args.out, args.count, seed=args.seed, categories=args.categories,
                            workers=args.workers, force=args.force, progress=sys.stderr.isatty())
    print(f"synth cads: {cat['count']} models in {len(cat['categories'])} categories "
          f"(seed {cat['seed']}) in {cat['seconds']:.1f} s -> {args.out}")
    return 0


def register_preview(sub: argparse._SubParsersAction) -> None:
    """Adds `cadret synth preview`."""
    p = sub.add_parser("preview", help="render contact sheets of a CAD database",
                       description="Renders one contact sheet (PNG) per category of a ShapeNet-layout "
                                   "folder. --out is a PNG path: sheets are written as "
                                   "<stem>_<category>.png next to it (or exactly --out with one category).")
    p.add_argument("--cads", required=True, help="CAD database folder (ShapeNet layout)")
    p.add_argument("--out", required=True, help="PNG path (stem of the per-category sheets)")
    p.add_argument("--per-sheet", type=int, default=24, help="models per sheet (default 24)")
    p.add_argument("--categories", nargs="+", default=None, metavar="CAT", help="only these categories")
    p.add_argument("--size", type=int, default=160, help="pixels per model tile (default 160)")
    p.set_defaults(func=_run_preview)


def _run_preview(args: argparse.Namespace) -> int:
    from synth.cads.preview import render_sheets

    paths = render_sheets(args.cads, args.out, per_sheet=args.per_sheet, categories=args.categories,
                          tile=args.size)
    print(f"synth preview: {len(paths)} sheet(s) -> {', '.join(str(p) for p in paths)}")
    return 0


def register_report(sub: argparse._SubParsersAction) -> None:
    """Adds `cadret synth report` (difficulty and realism figures of a CAD database)."""
    p = sub.add_parser("report", help="difficulty + realism figures of a CAD database",
                       description="Nearest-neighbour IoU within / across categories and realism "
                                   "statistics versus real ShapeNet samples; prints Markdown.")
    p.add_argument("--cads", required=True, help="CAD database folder")
    p.add_argument("--real", default=None, help="real ShapeNet v2 folder to compare with")
    p.add_argument("--json", default=None, help="also write the figures as JSON here")
    p.set_defaults(func=_run_report)


def _run_report(args: argparse.Namespace) -> int:
    from synth.cads.report import run_report

    print(run_report(args.cads, real=args.real, json_out=args.json))
    return 0


def register_realism(sub: argparse._SubParsersAction) -> None:
    """Adds `cadret synth realism` (the sim-to-real report: real scan crops vs simulated ones)."""
    from pathlib import Path

    p = sub.add_parser(
        "realism", help="sim-to-real report: real ScanNet crops vs simulated crops of the same categories",
        description="Crops the instances of the real ScanNet scene0000_00 (minimal-area boxes) and "
                    "simulated scenes of the same categories; prints occupancy share, surface "
                    "completeness, clutter share, point density and box tightness on both sides, and "
                    "the cross-validated AUC of a classifier telling real from simulated grids "
                    "(0.5: indistinguishable). Definitions: docs/SCANS.md, \"Sim-to-real\".")
    p.add_argument("--cads", required=True, help="CAD database folder (for the altered objects)")
    p.add_argument("--realdata", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "realdata"),
                   help="real sample folder holding scannet/scene0000_00 (default: ../shared/realdata)")
    p.add_argument("--scenes", type=int, default=24, help="simulated scenes (default 24)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenes, subsampling and folds (default 0)")
    p.add_argument("--preset", choices=PRESET_NAMES, default="default",
                   help="simulator preset (default: default)")
    p.add_argument("--fitted-bottom", choices=FITTED_BOTTOMS, default="floor",
                   help="simulated fitted boxes reach the floor as a real segment does (default), or "
                        "stop at the object's lowest point (the report before 2026-12-25)")
    p.add_argument("--per-real", type=int, default=4,
                   help="simulated crops kept per real crop of the same category (default 4)")
    p.add_argument("--workers", type=int, default=1, help="processes (default 1; output identical)")
    p.add_argument("--json", default=None, help="also write the report as JSON here")
    p.add_argument("--figures", default=None, help="folder for crops_real_vs_sim_<preset>.png")
    p.add_argument("--pictures", action="store_true",
                   help="also the scene pictures (fused_scene.png, object_clean_vs_scanned.png, "
                        "observed_mask.png) into --figures")
    p.add_argument("--pictures-only", action="store_true",
                   help="only those scene pictures (no report; about 40 s of CPU)")
    p.set_defaults(func=_run_realism)


def _run_realism(args: argparse.Namespace) -> int:
    from synth.scans.realism import run_cli

    return run_cli(args)
