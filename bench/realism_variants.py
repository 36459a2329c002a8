"""The sim-to-real report (`cadret synth realism`) for simulator variants, over several seeds.

Each variant is a preset with some `ScanConfig` fields replaced (`noise.` / `room.` reach into the
noise model and the room), run through `synth.scans.realism.run_report` with the same real crops;
prints the domain classifier's AUCs and the statistics that moved, one row per variant and seed,
then the mean over seeds (docs/EXPERIMENTS.md, "2026-12-25: steering the simulator by its domain gap").

    PYTHONPATH=. python bench/realism_variants.py --cads <db> --seeds 0 1 2 --variant default \
        --variant holes20 noise.patch_dropout=0.2 --variant frames12 frames=12 [--json OUT]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

AUCS = (("fitted", "real_vs_simulated_fitted"), ("gt", "real_vs_simulated_gt"),
        ("instance", "real_vs_simulated_fitted_instance_crops"), ("sim_vs_sim", "simulated_vs_simulated_fitted"))
STATS = ("occupied_share", "surface_completeness", "clutter_share", "floor_share")


def configured(base, assignments: list[str]):
    """Returns the preset `base` with `field=value` (or `noise.field=value`, `room.field=value`) set."""
    cfg = base
    for item in assignments:
        key, _, raw = item.partition("=")
        value = json.loads(raw)
        if isinstance(value, list):
            value = tuple(value)
        part, _, name = key.rpartition(".")
        if part:
            cfg = dataclasses.replace(cfg, **{part: dataclasses.replace(getattr(cfg, part), **{name: value})})
        else:
            cfg = dataclasses.replace(cfg, **{name: value})
    return cfg


def main(argv: list[str] | None = None) -> int:
    from synth.scans.presets import PRESETS
    from synth.scans.realism import run_report
    from synth.scans.repredict import FITTED_BOTTOMS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cads", required=True)
    p.add_argument("--realdata", default=str(Path(__file__).resolve().parents[2] / "shared" / "realdata"))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--scenes", type=int, default=20)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--base", default="default", help="preset the variants change (default: default)")
    p.add_argument("--variant", nargs="+", action="append", required=True, metavar=("NAME", "FIELD=VALUE"),
                   help="a name, then the fields it changes (none: the base preset itself)")
    p.add_argument("--fitted-bottom", choices=FITTED_BOTTOMS, default="floor",
                   help="the simulated fitted boxes' bottom (synth.scans.repredict.segment_box)")
    p.add_argument("--json")
    args = p.parse_args(argv)
    rows = []
    for name, *sets in args.variant:
        PRESETS[f"variant:{name}"] = configured(PRESETS[args.base], sets)
        for seed in args.seeds:
            rep = run_report(args.cads, args.realdata, scenes=args.scenes, seed=seed, preset=f"variant:{name}",
                             workers=args.workers, fitted_bottom=args.fitted_bottom)
            row = {"variant": name, "sets": sets, "seed": seed}
            row.update({k: rep["auc"][key]["mean"] for k, key in AUCS})
            row.update({f"{s}_sim": rep["simulated_fitted"][s]["median"] for s in STATS})
            row.update({f"{s}_real": rep["real"][s]["median"] for s in STATS})
            rows.append(row)
            print(json.dumps(row), flush=True)
    print("\n| variant | seeds | AUC fitted | AUC gt | AUC instance | AUC sim vs sim | " +
          " | ".join(f"{s} (real {rows[0][s + '_real']:.3f})" for s in STATS) + " |")
    print("|---" * (6 + len(STATS)) + "|")
    for name in dict.fromkeys(r["variant"] for r in rows):
        mine = [r for r in rows if r["variant"] == name]
        cells = [" / ".join(f"{r[k]:.3f}" for r in mine) + f" (mean {np.mean([r[k] for r in mine]):.3f})"
                 for k, _ in AUCS]
        cells += [f"{np.mean([r[s + '_sim'] for r in mine]):.3f}" for s in STATS]
        print(f"| {name} | {len(mine)} | " + " | ".join(cells) + " |")
    if args.json:
        from cadret.atomic import write_text_atomic

        write_text_atomic(Path(args.json), json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
