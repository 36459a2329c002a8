"""Retrieval pictures like the paper's: query crop, top-5 retrieved CADs, ground truth (PNG).

Objects are drawn from their 32^3 grids with the proxy's renderer (``model.proxy.render``:
surface voxels, z-buffered, shaded by depth and normal), from one oblique front view, so the
pictures show exactly what the methods compare. A green frame marks a retrieval in the
ground-truth set, red one outside it; the legend under the grid says so.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

VIEW = ((210.0, 30.0),)  # (azimuth, elevation): front-left, slightly from above
IMAGE_SIZE = 128


def render_grid(occupancy: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Returns an (H, W, 3) float RGB picture in [0, 1] of one (R, R, R) grid, white background."""
    from model.proxy.render import RenderConfig, render_views

    comp, cov = render_views(
        np.asarray(occupancy, dtype=bool), np.asarray(scale, dtype=np.float32),
        RenderConfig(image_size=IMAGE_SIZE, views=VIEW),
    )
    img = np.clip(comp[0].transpose(1, 2, 0) * 1.5, 0.0, 1.0)  # composites lie in [0, 2/3]
    img[~cov[0]] = 1.0
    return img


GROUND_TRUTH_LEGEND = ("retrieval in the ground-truth set", "retrieval outside the ground-truth set")


def retrieval_figure(
    path: Path | str,
    rows: list[dict],
    title: str = "",
    legend: tuple[str, str] = GROUND_TRUTH_LEGEND,
) -> Path:
    """Writes a PNG grid: one row per query (query, top-5, ground truth); returns the path.

    Args:
        rows: per query {"query": (occ (R,R,R), scale (3,)), "query_label": str,
            "retrieved": [(occ, scale, label, correct: bool | None)] * <=5,
            "gt": (occ, scale, label) or None}.
        legend: what the green (correct) and red (not correct) frames mean.
    """
    from matplotlib.patches import Patch

    from cadret.atomic import SHARED
    from model.plotting import pyplot, save_png

    plt = pyplot()
    if not rows:
        raise ValueError("retrieval_figure needs at least one row")
    ncols = 7 if any(row.get("gt") is not None for row in rows) else 6
    fig, axes = plt.subplots(len(rows), ncols, figsize=(ncols * 1.6, len(rows) * 1.75), squeeze=False)
    heads = ["query"] + [f"top {i}" for i in range(1, 6)] + ["ground truth"]
    for r, row in enumerate(rows):
        cells = [(row["query"][0], row["query"][1], row.get("query_label", ""), None)]
        cells += list(row["retrieved"])[:5]
        cells += [None] * (6 - len(cells))
        gt = row.get("gt")
        if ncols == 7:
            cells.append(None if gt is None else (gt[0], gt[1], gt[2], None))
        for c, cell in enumerate(cells):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(heads[c], fontsize=8)
            if cell is None:
                ax.axis("off")
                continue
            occ, scale, label, correct = cell
            ax.imshow(render_grid(occ, scale))
            ax.set_xlabel(label, fontsize=6)
            color = {True: "tab:green", False: "tab:red", None: "0.6"}[correct]
            for spine in ax.spines.values():
                spine.set_edgecolor(color)
                spine.set_linewidth(2.5 if correct is not None else 1.0)
    if title:
        fig.suptitle(title, fontsize=9)
    frames = [Patch(facecolor="none", edgecolor="tab:green", linewidth=2.5, label=legend[0]),
              Patch(facecolor="none", edgecolor="tab:red", linewidth=2.5, label=legend[1]),
              Patch(facecolor="none", edgecolor="0.6", linewidth=1.0,
                    label="query / ground truth (reference)" if ncols == 7 else "query")]
    fig.legend(handles=frames, loc="lower center", ncol=3, fontsize=8, frameon=False)
    height = fig.get_figheight()
    # the bottom 0.4 inch holds the legend, the top 0.15 inch keeps the title off the headings
    fig.tight_layout(rect=(0, 0.4 / height, 1, 1 - (0.15 / height if title else 0.0)))
    return save_png(fig, path, dpi=110, permissions=SHARED)  # mode as a plain open() gave it


def benchmark_figure(
    path: Path | str, benchmark, top5: np.ndarray, queries: list[int], title: str = ""
) -> Path:
    """Writes the retrieval picture of chosen test queries for one method's (Q, 5) top-5 rows."""
    from evaluation.report import category_names

    names = category_names(sorted(set(benchmark.cad_categories.tolist()) | set(benchmark.query_categories.tolist())))
    rows = []
    for q in queries:
        gt = benchmark.ground_truth[q]
        retrieved = []
        for c in top5[q]:
            if c < 0:
                continue
            retrieved.append(
                (benchmark.cad_occupancy[c], benchmark.cad_scale[c], names[benchmark.cad_categories[c]], int(c) in gt)
            )
        g = gt[0]
        rows.append({
            "query": (benchmark.query_occupancy[q], benchmark.query_scale[q]),
            "query_label": f"{names[benchmark.query_categories[q]]} {benchmark.queries.object_key[q]}",
            "retrieved": retrieved,
            "gt": (benchmark.cad_occupancy[g], benchmark.cad_scale[g], names[benchmark.cad_categories[g]]),
        })
    return retrieval_figure(path, rows, title)


def pick_queries(benchmark, count: int, seed: int = 0) -> list[int]:
    """Returns up to ``count`` query rows, one per category in turn (seeded), for the pictures."""
    rng = np.random.default_rng(seed)
    by_cat: dict[str, list[int]] = {}
    for i, c in enumerate(benchmark.query_categories):
        by_cat.setdefault(str(c), []).append(i)
    pools = [list(rng.permutation(v)) for _, v in sorted(by_cat.items())]
    out: list[int] = []
    while len(out) < count and any(pools):
        for pool in pools:
            if pool and len(out) < count:
                out.append(int(pool.pop()))
    return out
