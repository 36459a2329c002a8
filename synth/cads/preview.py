"""Contact sheets of a CAD database: one PNG per category, a shaded view of each model.

Rendering is a small z-buffered point-splat rasteriser (numpy only): every triangle is
sampled densely enough in screen space to leave no holes, each sample keeps its depth and
its face's Lambert shade, and the nearest sample wins per pixel. The camera looks at the
front (-Z) from the front-right and above, orthographically.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from cadret.atomic import SHARED, atomic_write
from synth.cads.parts import rotation


def render(vertices: np.ndarray, faces: np.ndarray, size: int = 160,
           color: tuple = (0.55, 0.62, 0.75), azimuth: float = 0.6, elevation: float = 0.45,
           seed: int = 0) -> np.ndarray:
    """Returns an RGB image (size, size, 3) float in [0, 1] of the mesh on white.

    vertices: (N, 3) float, any frame with +Y up and front -Z; faces: (M, 3) int.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    v = v - (v.min(0) + v.max(0)) / 2
    R = rotation("x", -elevation) @ rotation("y", azimuth)
    p = v @ R.T  # (N, 3) view frame: x right, y up, z away from the camera
    half = np.abs(p[:, :2]).max() * 1.08 + 1e-9
    scr = np.empty_like(p)
    scr[:, 0] = (p[:, 0] / half + 1) * 0.5 * (size - 1)
    scr[:, 1] = (1 - p[:, 1] / half) * 0.5 * (size - 1)
    scr[:, 2] = p[:, 2]
    tri = scr[f]  # (M, 3, 3)
    nrm = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12
    light = np.array([-0.4, 0.6, -0.7])
    light /= np.linalg.norm(light)
    shade = 0.3 + 0.7 * np.abs(nrm @ light)  # (M,) two-sided: robust to any winding
    e1, e2 = tri[:, 1, :2] - tri[:, 0, :2], tri[:, 2, :2] - tri[:, 0, :2]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])  # pixels^2
    edge = np.maximum(np.linalg.norm(e1, axis=1), np.linalg.norm(e2, axis=1))
    n = np.ceil(4.0 * area + 3 * edge).astype(np.int64) + 3  # (M,) samples per triangle
    owner = np.repeat(np.arange(len(f)), n)
    rng = np.random.default_rng(seed)
    a, b = rng.random(len(owner)), rng.random(len(owner))
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    t = tri[owner]
    pts = t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
    ix = np.clip(np.round(pts[:, 0]).astype(np.int64), 0, size - 1)
    iy = np.clip(np.round(pts[:, 1]).astype(np.int64), 0, size - 1)
    pix = iy * size + ix
    zbuf = np.full(size * size, np.inf)
    np.minimum.at(zbuf, pix, pts[:, 2])
    win = pts[:, 2] <= zbuf[pix]
    img = np.ones((size * size, 3))
    # depth cue: farther surfaces slightly darker, so overlapping parts separate visually
    zr = (pts[win, 2] - p[:, 2].min()) / (np.ptp(p[:, 2]) + 1e-9)
    s = shade[owner[win]] * (1 - 0.25 * zr)
    img[pix[win]] = np.clip(s[:, None] * np.asarray(color)[None], 0, 1)
    return img.reshape(size, size, 3)


def _pick(entries: list, per_sheet: int) -> list:
    """Returns up to ``per_sheet`` entries, round-robin over families so each one shows."""
    by_fam: dict[str, list] = {}
    for e in entries:
        by_fam.setdefault(e[1], []).append(e)
    out, k = [], 0
    fams = sorted(by_fam)
    while len(out) < min(per_sheet, len(entries)):
        for fam in fams:
            if k < len(by_fam[fam]) and len(out) < per_sheet:
                out.append(by_fam[fam][k])
        k += 1
    return out


def render_sheets(cads: str | os.PathLike, out: str | os.PathLike, per_sheet: int = 24,
                  categories: list[str] | None = None, tile: int = 160, cols: int = 6) -> list[Path]:
    """Writes one contact sheet per category of the ShapeNet-layout folder ``cads``.

    Returns the PNG paths: ``<out stem>_<category>.png`` next to ``out`` (exactly ``out``
    when a single category is rendered).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from geometry import load_mesh
    from readers.shapenet import read_catalog

    if per_sheet < 1:
        raise ValueError(f"per_sheet: must be >= 1, got {per_sheet}")
    if tile < 32:
        raise ValueError(f"tile: must be >= 32 pixels, got {tile}")
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise ValueError(f"out: expected a .png path, got {out}")
    entries = read_catalog(cads)
    if not entries:
        raise ValueError(f"cads: no models found under {cads}")
    by_cat: dict[str, list] = {}
    for e in entries:
        pj = Path(e.mesh_path).with_name("model_normalized.params.json")
        fam = json.loads(pj.read_text())["family"] if pj.is_file() else "-"
        by_cat.setdefault(e.synset, []).append((e, fam))
    wanted = sorted(by_cat)
    if categories:
        from synth.cads.categories import resolve

        wanted = [resolve(c) for c in categories]
        missing = [s for s in wanted if s not in by_cat]
        if missing:
            raise ValueError(f"categories: not in {cads}: {', '.join(missing)}")
    out.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    palette = plt.get_cmap("tab20")
    for ci, synset in enumerate(wanted):
        chosen = _pick(by_cat[synset], per_sheet)
        rows = int(np.ceil(len(chosen) / cols))
        fig, axes = plt.subplots(rows, cols, figsize=(cols * tile / 80, rows * tile / 80 + 0.4), dpi=80,
                                 squeeze=False)
        color = palette(ci % 20)[:3]
        for k, ax in enumerate(axes.ravel()):
            ax.axis("off")
            if k >= len(chosen):
                continue
            e, fam = chosen[k]
            mesh = load_mesh(e.mesh_path)
            ax.imshow(render(mesh.vertices, mesh.faces, tile, color=tuple(0.35 + 0.55 * np.array(color))))
            ax.set_title(f"{fam} {e.model_id[:6]}", fontsize=7)
        name = chosen[0][0].category.replace(" ", "_")
        fig.suptitle(f"{chosen[0][0].category} ({synset}): {len(chosen)} of {len(by_cat[synset])} models",
                     fontsize=10)
        fig.tight_layout()
        path = out if len(wanted) == 1 else out.with_name(f"{out.stem}_{name}.png")
        with atomic_write(path, "wb", permissions=SHARED) as handle:
            fig.savefig(handle, format="png", dpi=80)
        plt.close(fig)
        paths.append(path)
    return paths
