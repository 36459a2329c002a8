"""Difficulty and realism figures of a CAD database (used by `cadret synth report`).

Difficulty: for every model, the 32^3 solid-occupancy IoU with its nearest neighbour in its
own category and in the other categories, under two normalisations:
- ``box``: the project's anisotropic box filling (``geometry.voxelize_mesh`` default);
- ``cube``: aspect kept, the mesh centred in a cube of its largest extent (comparable with
  ShapeNet's binvox grids).
All pairs are compared (no subsampling): intersections are one matrix product.

Realism: triangle count, connected parts (after welding vertices closer than 1e-6), occupied share
of the 32^3 grid (box and cube), and bounding-box aspect ratios, for the database and for a
folder of real ShapeNet models side by side.
"""

from __future__ import annotations

import json
import os

import numpy as np

from cadret.atomic import SHARED, write_text_atomic


def _features(mesh_path: str) -> dict:
    """Returns the voxel grids (bit-packed) and statistics of one mesh file."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from geometry import OrientedBox, load_mesh, voxelize_mesh

    mesh = load_mesh(mesh_path)
    lo, hi = mesh.bounds
    ext = hi - lo
    box = voxelize_mesh(mesh, solid=True).occupancy
    cube_box = OrientedBox((lo + hi) / 2, np.full(3, float(ext.max())), np.eye(3))
    cube = voxelize_mesh(mesh, solid=True, box=cube_box).occupancy
    # OBJ exporters split vertices per face (UV seams, normals): weld them by position first,
    # then faces sharing a vertex belong to the same part (face-vertex incidence graph)
    _, inv = np.unique(np.round(np.asarray(mesh.vertices) / 1e-6).astype(np.int64), axis=0,
                       return_inverse=True)
    faces = inv.reshape(-1)[np.asarray(mesh.faces)]  # (F, 3) welded vertex ids
    n, nv = len(faces), int(inv.max()) + 1
    rows = np.repeat(np.arange(n), 3)
    inc = coo_matrix((np.ones(3 * n), (rows, faces.ravel())), shape=(n, nv)).tocsr()
    graph = inc @ inc.T  # (F, F) faces sharing a vertex
    parts = connected_components(graph, directed=False)[0]
    return {
        "box": np.packbits(box.ravel()),
        "cube": np.packbits(cube.ravel()),
        "triangles": int(len(mesh.faces)),
        "parts": int(parts),
        "occ_box": float(box.mean()),
        "occ_cube": float(cube.mean()),
        "h_over_w": float(ext[1] / ext[0]),
        "d_over_w": float(ext[2] / ext[0]),
    }


def extract(paths: list[str], workers: int = 2) -> list[dict]:
    """Returns ``_features`` of each mesh path (in order), using ``workers`` processes."""
    if workers <= 1 or len(paths) < 32:
        return [_features(p) for p in paths]
    import multiprocessing as mp

    with mp.get_context("fork").Pool(workers) as pool:
        return pool.map(_features, paths, chunksize=16)


def nearest_neighbour_iou(grids: np.ndarray, labels: np.ndarray, block: int = 1024):
    """Returns (within (N,), across (N,)) nearest-neighbour IoU per model.

    grids: (N, V) bool flattened occupancies; labels: (N,) category of each model.
    within[i] = max IoU with another model of the same label (nan if it is alone),
    across[i] = max IoU with a model of another label (nan if there is none).
    """
    x = grids.astype(np.float32)  # (N, V)
    size = x.sum(1)  # (N,)
    n = len(x)
    within = np.full(n, np.nan)
    across = np.full(n, np.nan)
    for s in range(0, n, block):
        inter = x[s:s + block] @ x.T  # (B, N)
        union = size[s:s + block, None] + size[None, :] - inter
        iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
        rows = np.arange(s, min(s + block, n))
        iou[rows - s, rows] = -1.0  # a model is not its own neighbour
        same = labels[rows, None] == labels[None, :]
        w = np.where(same, iou, -1.0).max(1)
        a = np.where(~same, iou, -1.0).max(1)
        within[rows] = np.where(w >= 0, w, np.nan)
        across[rows] = np.where(a >= 0, a, np.nan)
    return within, across


def _q(values, fmt: str = "{:.0f}") -> str:
    v = np.asarray(values, dtype=np.float64)
    if len(v) == 0:
        return "-"
    p25, p50, p75 = np.percentile(v, [25, 50, 75])
    if len(v) < 8:
        return ", ".join(fmt.format(x) for x in sorted(v))
    return f"{fmt.format(p50)} ({fmt.format(p25)}-{fmt.format(p75)})"


def run_report(cads: str | os.PathLike, real: str | os.PathLike | None = None,
               json_out: str | os.PathLike | None = None, workers: int = 2) -> str:
    """Returns the Markdown report of ``cads`` (optionally against the real folder ``real``)."""
    from readers.shapenet import read_catalog

    entries = read_catalog(cads)
    if not entries:
        raise ValueError(f"cads: no models under {cads}")
    feats = extract([str(e.mesh_path) for e in entries], workers)
    labels = np.array([e.synset for e in entries])
    names = {e.synset: e.category for e in entries}
    fig: dict = {"cads": str(cads), "models": len(entries), "difficulty": {}, "realism": {}}
    lines = [f"Database: `{cads}` ({len(entries)} models, all pairs compared).", ""]
    for mode in ("box", "cube"):
        grids = np.stack([np.unpackbits(f[mode]).astype(bool) for f in feats])
        within, across = nearest_neighbour_iou(grids, labels)
        ok = ~np.isnan(within) & ~np.isnan(across)
        fig["difficulty"][mode] = {
            "within_mean": float(np.nanmean(within)), "across_mean": float(np.nanmean(across)),
            "nn_same_category": float((within[ok] > across[ok]).mean()),
            "near_duplicates_0.95": float((within[ok] > 0.95).mean()),
            "per_category": {names[s]: [float(np.nanmean(within[labels == s])),
                                        float(np.nanmean(across[labels == s]))]
                             for s in sorted(set(labels))},
        }
    d = fig["difficulty"]
    lines += ["| normalisation | NN IoU within category | NN IoU other categories | NN is same category | within-NN IoU > 0.95 |",
              "|---|---|---|---|---|"]
    for mode, label in (("box", "box-filled (project)"), ("cube", "aspect kept (cube, binvox-like)")):
        m = d[mode]
        lines.append(f"| {label} | {m['within_mean']:.3f} | {m['across_mean']:.3f} | "
                     f"{m['nn_same_category']:.1%} | {m['near_duplicates_0.95']:.1%} |")
    lines += ["", "| category | models | within (box) | across (box) | within (cube) | across (cube) |",
              "|---|---|---|---|---|---|"]
    for s in sorted(set(labels), key=lambda s: -int((labels == s).sum())):
        b, c = d["box"]["per_category"][names[s]], d["cube"]["per_category"][names[s]]
        lines.append(f"| {names[s]} | {int((labels == s).sum())} | {b[0]:.3f} | {b[1]:.3f} | {c[0]:.3f} | {c[1]:.3f} |")

    groups = [("ours, all", list(range(len(entries))))]
    real_feats, real_entries = [], []
    if real is not None:
        real_entries = read_catalog(real)
        real_feats = extract([str(e.mesh_path) for e in real_entries], 1)
        for s in sorted({e.synset for e in real_entries}):
            groups.append((f"ours, {names.get(s, s)}", [i for i, e in enumerate(entries) if e.synset == s]))
    rows = [(g, [feats[i] for i in idx]) for g, idx in groups]
    if real is not None:
        for s in sorted({e.synset for e in real_entries}):
            rows.append((f"real ShapeNet, {real_entries[[e.synset for e in real_entries].index(s)].category}",
                         [f for f, e in zip(real_feats, real_entries, strict=True) if e.synset == s]))
        if len(real_entries) > 1:  # the real chairs' own nearest-neighbour IoU, for reference
            rl = np.array([e.synset for e in real_entries])
            for mode in ("box", "cube"):
                g = np.stack([np.unpackbits(f[mode]).astype(bool) for f in real_feats])
                w, a = nearest_neighbour_iou(g, rl)
                fig["difficulty"][f"real_{mode}"] = {"within": [None if np.isnan(x) else float(x) for x in w],
                                                     "across": [None if np.isnan(x) else float(x) for x in a],
                                                     "labels": rl.tolist()}
    lines += ["", "Realism: median (25th-75th percentile); lists when fewer than 8 models.", "",
              "| set | models | triangles | connected parts | occupied 32^3 (box) | occupied 32^3 (cube) | height/width | depth/width |",
              "|---|---|---|---|---|---|---|---|"]
    for g, fs in rows:
        if not fs:
            continue
        fig["realism"][g] = {k: [f[k] for f in fs] for k in ("triangles", "parts", "occ_box", "occ_cube",
                                                                   "h_over_w", "d_over_w")}
        lines.append(f"| {g} | {len(fs)} | {_q([f['triangles'] for f in fs])} | {_q([f['parts'] for f in fs])} | "
                     f"{_q([f['occ_box'] for f in fs], '{:.2f}')} | {_q([f['occ_cube'] for f in fs], '{:.2f}')} | "
                     f"{_q([f['h_over_w'] for f in fs], '{:.2f}')} | {_q([f['d_over_w'] for f in fs], '{:.2f}')} |")
    if "real_box" in fig["difficulty"]:
        rb, rc = fig["difficulty"]["real_box"], fig["difficulty"]["real_cube"]
        chairs = [i for i, lab in enumerate(rb["labels"]) if lab == "03001627"]
        if chairs:
            lines += ["", "Real ShapeNet chairs (4 samples), NN IoU within the 4 / with the 2 non-chairs: "
                      f"box {np.mean([rb['within'][i] for i in chairs]):.3f} / {np.mean([rb['across'][i] for i in chairs]):.3f}, "
                      f"cube {np.mean([rc['within'][i] for i in chairs]):.3f} / {np.mean([rc['across'][i] for i in chairs]):.3f}."]
    if json_out is not None:
        write_text_atomic(json_out, json.dumps(fig, indent=1) + "\n", permissions=SHARED)
    return "\n".join(lines)
