"""Overlap of occupancy grids in the box frame: quarter turns about +Y, bit-packed grids and
the scores re-ranking compares a query with its candidate CADs by.

Grids are (R, R, R) bool indexed [x, y, z] in the box frame (docs/ARCHITECTURE.md, "The one
normalisation"); packed grids are ``np.packbits`` of the C-order grid, R^3 / 8 bytes a row,
as the crop files store them.
"""

from __future__ import annotations

import functools
import math

import numpy as np

OVERLAP_KINDS: tuple[str, ...] = ("iou", "coverage", "tolerant")


def turn_grid(occupancy: np.ndarray, quarter_turns: int) -> np.ndarray:
    """Returns the grid of the same object in the box turned by ``quarter_turns`` * 90 degrees
    about its +Y (``OrientedBox.turned``: new X = -old Z, new Z = old X).

    Voxel (i, j, k) of one turn holds old voxel (k, j, R - 1 - i): ``np.rot90`` over axes
    (x, z). The padding is the same on every side, so the turned grid is what voxelising the
    points in the turned box gives (tests/geometry/test_overlap.py).
    """
    return np.rot90(occupancy, k=int(quarter_turns) % 4, axes=(0, 2))


def turn_scale(scale: np.ndarray, quarter_turns: int) -> np.ndarray:
    """Returns the scale vector of the turned box: X and Z swapped on odd turns."""
    scale = np.asarray(scale)
    return scale[[2, 1, 0]] if int(quarter_turns) % 2 else scale


def resize_grid(occupancy: np.ndarray, factors) -> np.ndarray:
    """Returns the (R, R, R) grid of the same object in its box scaled by ``factors`` (x, y, z)
    about the box centre: a factor below 1 is a tighter box, so the object fills more of the grid.

    Nearest-voxel resampling: new voxel i holds the old voxel under its centre, c + (i + 0.5 -
    c) f with c = R / 2 (the padding is the same on every side, so the grid centre is the box
    centre); voxels that fall outside the old grid are empty.
    """
    occ = np.asarray(occupancy, dtype=bool)
    r = occ.shape[-1]
    idx, inside = [], []
    for f in np.asarray(factors, dtype=np.float64):
        i = np.floor(r / 2 + (np.arange(r) + 0.5 - r / 2) * f).astype(np.int64)
        inside.append((i >= 0) & (i < r))
        idx.append(np.clip(i, 0, r - 1))
    out = occ[np.ix_(*idx)]
    return out & inside[0][:, None, None] & inside[1][None, :, None] & inside[2][None, None, :]


def resize_scale(scale: np.ndarray, factors) -> np.ndarray:
    """Returns the unit-norm box proportions of the box scaled by ``factors``."""
    s = np.asarray(scale, dtype=np.float64) * np.asarray(factors, dtype=np.float64)
    return s / np.linalg.norm(s)


def surface_shell(occupancy: np.ndarray) -> np.ndarray:
    """Returns the surface voxels of solid grids ((..., R, R, R) bool): the occupied voxels with
    an empty (or outside) 6-neighbour. A scan sees surfaces, so re-ranking compares a query
    with its candidates' shells rather than their solids (docs/EXPERIMENTS.md)."""
    occ = np.asarray(occupancy, dtype=bool)
    lead = [(0, 0)] * (occ.ndim - 3)
    p = np.pad(occ, lead + [(1, 1)] * 3)  # outside the grid counts as empty
    c = (..., slice(1, -1), slice(1, -1), slice(1, -1))
    inner = np.ones_like(occ)
    for axis in (-3, -2, -1):
        for lo, hi in ((2, None), (0, -2)):
            index = list(c)
            index[axis] = slice(lo, hi)
            inner &= p[tuple(index)]
    return occ & ~inner


def pack_grids(occupancy: np.ndarray) -> np.ndarray:
    """Returns (N, R^3 / 8) uint8: each (R, R, R) bool grid of (N, R, R, R) bit-packed."""
    occ = np.asarray(occupancy, dtype=bool)
    return np.packbits(occ.reshape(len(occ), -1), axis=1)


@functools.lru_cache(maxsize=8)
def floor_mask(resolution: int, layers: int) -> np.ndarray:
    """Returns (R^3 / 8,) uint8, read-only: the packed mask of every voxel of an (R, R, R) grid
    but its ``layers`` lowest in Y (the box's up axis)."""
    keep = np.ones((resolution,) * 3, dtype=bool)
    keep[:, :layers, :] = False
    mask = pack_grids(keep[None])[0]
    mask.flags.writeable = False
    return mask


def _words(packed: np.ndarray) -> np.ndarray:
    """The packed rows as uint64 words (popcounts over 8 bytes at a time)."""
    packed = np.ascontiguousarray(packed, dtype=np.uint8)
    if packed.shape[-1] % 8:
        return packed
    return packed.view(np.uint64)


def popcounts(packed: np.ndarray) -> np.ndarray:
    """Returns the number of occupied voxels of each packed row (..., B) -> (...,) int64."""
    return np.bitwise_count(_words(packed)).sum(axis=-1, dtype=np.int64)


def dilate_packed(packed: np.ndarray) -> np.ndarray:
    """Returns packed 32^3 grids (N, 4096) uint8 dilated by one voxel along each axis (the
    6-neighbourhood), computed on the packed words: a z-row of 32 voxels is one big-endian
    32-bit word, so a z step is a bit shift, a y step one word and an x step 32 words."""
    packed = np.ascontiguousarray(packed, dtype=np.uint8)
    if packed.shape[-1] != 4096:
        raise ValueError(f"`packed` must hold 32^3 grids (4096 bytes a row), got {packed.shape[-1]}")
    w = packed.view(">u4").astype(np.uint32).reshape(len(packed), 32, 32)  # [n, x, y] z-rows
    out = w | (w << 1) | (w >> 1)
    out[:, :, 1:] |= w[:, :, :-1]
    out[:, :, :-1] |= w[:, :, 1:]
    out[:, 1:, :] |= w[:, :-1, :]
    out[:, :-1, :] |= w[:, 1:, :]
    return out.reshape(len(packed), 1024).astype(">u4").view(np.uint8)


def _intersections(q: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(Q, C) popcounts of the AND of word rows q (Q, W) and c (C, W)."""
    # a row's count fits 16 bits at 32^3 (32,768 voxels): the narrow sum is 3x faster
    acc = np.uint16 if q.shape[-1] * q.itemsize * 8 < 1 << 16 else np.int64
    inter = np.empty((len(q), len(c)), dtype=np.int64)
    for i, row in enumerate(q):  # one query at a time: no (Q, C, words) temporary
        inter[i] = np.bitwise_count(c & row).sum(axis=-1, dtype=acc)
    return inter


def packed_overlap(queries: np.ndarray, cads: np.ndarray, kind: str = "iou",
                   cad_counts: np.ndarray | None = None, excess: float = 1.0) -> np.ndarray:
    """Returns (Q, C) overlap scores in [0, 1] of packed query grids (Q, B) and CAD grids (C, B).

    ``iou``: |q & c| / (|c| + excess |q - c|), with ``excess`` 1 the IoU |q & c| / |q | c|; below
    1 the query voxels no CAD surface explains (clutter in the box) cost less; ``coverage``:
    |q & c| / |q|, the share of the query that the CAD explains (blind to CAD voxels the scan
    does not show); ``tolerant`` (32^3 only): (|q & D(c)| + |D(q) & c|) / (|q| + |c|) with D the
    one-voxel dilation, the share of each surface within one voxel of the other, so a box a
    voxel off does not zero the overlap of thin shells. ``cad_counts`` (C,) are the CADs' popcounts when the caller holds them.
    """
    if kind not in OVERLAP_KINDS:
        raise ValueError(f"`kind` must be one of {OVERLAP_KINDS}, got {kind!r}")
    if not 0.0 <= excess <= 1.0:  # a share of the IoU's weight; below 0 the score would leave [0, 1]
        raise ValueError(f"`excess` must be in [0, 1], got {excess}")
    q, c = _words(queries), _words(cads)
    nq = np.bitwise_count(q).sum(axis=-1, dtype=np.int64)[:, None]  # (Q, 1)
    if kind == "tolerant":
        nc = (popcounts(cads) if cad_counts is None else np.asarray(cad_counts))[None, :]
        near = (_intersections(q, _words(dilate_packed(cads)))
                + _intersections(_words(dilate_packed(queries)), c))
        return near / np.maximum(nq + nc, 1)
    inter = _intersections(q, c)
    if kind == "coverage":
        return inter / np.maximum(nq, 1)
    nc = (popcounts(cads) if cad_counts is None else np.asarray(cad_counts))[None, :]
    if excess != 1.0:
        return inter / np.maximum(nc + excess * (nq - inter), 1)
    return inter / np.maximum(nq + nc - inter, 1)


def size_agreement(query_size: float, cad_sizes: np.ndarray, tau: float) -> np.ndarray:
    """Returns (C,) ``exp(-ln(d_q / d_c)^2 / tau^2)`` of real box diagonals in metres: 1 for the
    same size, falling off with their ratio; 1 where a CAD's size is unknown (NaN). The log
    ratio: a box twice the size is as far as one half the size."""
    sizes = np.asarray(cad_sizes, np.float64)
    if not (tau > 0) or not (math.isfinite(query_size) and query_size > 0):
        raise ValueError(f"size_agreement needs tau > 0 and a finite query size > 0, got {tau}, {query_size}")
    out = np.ones(sizes.shape)
    known = np.isfinite(sizes) & (sizes > 0)
    out[known] = np.exp(-np.log(query_size / sizes[known]) ** 2 / (tau * tau))
    return out


def scale_agreement(query_scales: np.ndarray, cad_scales: np.ndarray, tau: float) -> np.ndarray:
    """Returns (Q, C) ``exp(-||s_q - s_c||^2 / tau^2)`` of unit-norm box proportions: 1 for the
    same proportions, falling off as they differ (tau = 0: no scale term, all ones)."""
    if tau <= 0:
        return np.ones((len(query_scales), len(cad_scales)))
    d = np.asarray(query_scales, np.float64)[:, None, :] - np.asarray(cad_scales, np.float64)[None]
    return np.exp(-np.einsum("qcd,qcd->qc", d, d) / (tau * tau))
