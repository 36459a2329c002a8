"""Difficulty + realism report of a CAD database (the figures of docs/CADS.md).

    nice .venv/bin/python bench/cads_report.py --cads /tmp/db --real ../shared/realdata/shapenet-v2

Same as `cadret synth report`; prints Markdown tables.
"""

from __future__ import annotations

import argparse

from synth.cads.report import run_report


def main() -> None:
    ap = argparse.ArgumentParser(description="difficulty + realism report of a CAD database")
    ap.add_argument("--cads", required=True)
    ap.add_argument("--real", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print(run_report(args.cads, real=args.real, json_out=args.json, workers=args.workers))


if __name__ == "__main__":
    main()
