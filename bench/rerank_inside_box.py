"""Probe (docs/EXPERIMENTS.md, "padding out of the re-rank overlap"): runs a command with the
re-ranker reading only the query voxels inside the box, not its padding. A CAD fills the inner
grid, so a padding voxel (the floor, a wall, a neighbour just outside the box) is never
explained by a candidate; it adds the same e |q_pad| to every candidate's union.

    python bench/rerank_inside_box.py cadret evaluate-real --checkpoint CKPT ... --json OUT
    python bench/rerank_inside_box.py bench/rerank_select.py --checkpoint CKPT ... --variants checkpoint
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import index.rerank as rerank  # noqa: E402
from geometry.overlap import surface_shell  # noqa: E402

PADDING = 2  # geometry.GridSpec's default: the grids of the service and of every scan set here


def shell_inside_box(grids: np.ndarray) -> np.ndarray:
    """The surface shell of (..., R, R, R) grids with the padding voxels emptied."""
    shell = surface_shell(grids)
    r = shell.shape[-1]
    inside = np.zeros(shell.shape[-3:], dtype=bool)
    inside[PADDING:r - PADDING, PADDING:r - PADDING, PADDING:r - PADDING] = True
    return shell & inside


if __name__ == "__main__":
    rerank.surface_shell = shell_inside_box  # what index.rerank.geometry_scores packs the query with
    command = sys.argv[1:]
    if not command:
        raise SystemExit(__doc__)
    if command[0] == "cadret":
        from cadret.cli import main

        raise SystemExit(main(command[1:]))
    sys.argv = command
    runpy.run_path(command[0], run_name="__main__")
