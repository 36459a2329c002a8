"""Probe (docs/EXPERIMENTS.md, "padding out of the re-rank overlap" and "the floor out of the
re-rank overlap"): runs a command with the re-ranker's overlap read on a part of the grid only.

``inside-box``: the query's voxels inside the box, not its padding. A CAD fills the inner grid,
so a padding voxel (the floor, a wall, a neighbour just outside the box) is never explained by a
candidate; it adds the same e |q_pad| to every candidate's union.
``above-floor``: both sides without the bottom padding and the lowest inner layer. An object on
the floor is never scanned from below, and the floor fills that layer of every query; there it
rewards the CADs with a closed bottom (a cabinet's, a bathtub's) over the ones on legs.

    python bench/rerank_region.py inside-box|above-floor cadret evaluate-real --checkpoint CKPT ... --json OUT
    python bench/rerank_region.py inside-box|above-floor bench/rerank_select.py --checkpoint CKPT ... --variants checkpoint
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import index.rerank as rerank  # noqa: E402
from geometry.overlap import pack_grids, packed_overlap, surface_shell  # noqa: E402

PADDING = 2  # geometry.GridSpec's default: the grids of the service and of every scan set here
REGIONS = ("inside-box", "above-floor")


def region_mask(region: str, resolution: int) -> np.ndarray:
    """(R, R, R) bool: the voxels the overlap reads."""
    r, p = resolution, PADDING
    keep = np.zeros((r, r, r), dtype=bool)
    if region == "inside-box":
        keep[p:r - p, p:r - p, p:r - p] = True
    else:  # above-floor: +Y is the box's up axis
        keep[:, p + 1:, :] = True
    return keep


def install(region: str, resolution: int = 32) -> None:
    """Patches ``index.rerank`` so that ``geometry_scores`` reads only ``region``."""
    keep = region_mask(region, resolution)
    if region == "inside-box":
        rerank.surface_shell = lambda grids: surface_shell(grids) & keep  # the query side
        return
    packed = pack_grids(keep[None])[0]

    def overlap(queries, cads, kind="iou", cad_counts=None, excess=1.0):
        return packed_overlap(queries & packed, cads & packed, kind, None, excess=excess)

    rerank.packed_overlap = overlap


if __name__ == "__main__":
    if len(sys.argv) < 3 or sys.argv[1] not in REGIONS:
        raise SystemExit(__doc__)
    install(sys.argv[1])
    command = sys.argv[2:]
    if command[0] == "cadret":
        from cadret.cli import main

        raise SystemExit(main(command[1:]))
    sys.argv = command
    runpy.run_path(command[0], run_name="__main__")
