"""Realism evidence: crop statistics measured identically on simulated and real scans, and
pictures (a fused scene, one object clean vs scanned, its observed mask).

Statistics per object crop, all from the reconstructed mesh vertices inside the padded box
(the part of a scan the encoder sees), with per-vertex labels (own object, floor, wall, other):
- occupied share: occupied voxels / voxels of the inner (unpadded) 28^3 box;
- coverage: share of 12 azimuth sectors about the box's up axis holding own-object points
  (a fully scanned object covers all 12; one against a wall misses the back sectors);
- surface noise: median over own points of the RMS plane residual of their 12 nearest
  neighbours (mm; flat noisy surfaces score high, clean ones ~0);
(points: area-weighted surface samples of the mesh, 2 per crop-voxel face area, labelled by
their triangle, so the figures do not depend on how finely each mesh is tessellated)
- clutter: shares of the crop's points on the floor, on walls, on other objects/clutter.
Simulated crops also get completeness against the clean instance: the share of its surface
voxels with a scanned voxel within one voxel.

Run: `python -m synth.scans.realism --cads DIR --out docs/scans` (writes PNGs + stats.json).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from geometry import (
    DEFAULT_GRID,
    GridSpec,
    OrientedBox,
    crop_points,
    voxelize_mesh,
    voxelize_points,
)

OWN, FLOOR_L, WALL_L, OTHER_L = 0, 1, 2, 3
REAL_CATEGORIES = {"bed": "bed", "couch": "sofa", "sofa": "sofa", "table": "table", "desk": "table",
                   "cabinet": "cabinet", "nightstand": "cabinet", "trashcan": "trash bin",
                   "trash can": "trash bin", "bookshelf": "bookshelf", "tv": "display",
                   "monitor": "display", "backpack": "bag", "bag": "bag", "stool": "chair",
                   "chair": "chair", "lamp": "lamp", "printer": "printer", "bathtub": "bathtub"}


def surface_samples(vertices: np.ndarray, faces: np.ndarray, vertex_labels: np.ndarray,
                    box: OrientedBox, spec: GridSpec = DEFAULT_GRID, per_voxel: float = 2.0,
                    seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Returns area-weighted surface samples (M, 3) world near `box` and their labels (M,).

    Sampling the surface (not the vertices) makes the statistics independent of the mesh's
    tessellation, which differs between ScanNet's decimated meshes and ours.
    """
    rng = np.random.default_rng(seed)
    half = box.extents / 2 + spec.margin(box.extents)
    cen = box.world_to_box(vertices[faces].mean(axis=1))
    near = np.all(np.abs(cen) <= half + 0.05, axis=1)
    tri = vertices[faces[near]]
    lab = vertex_labels[faces[near][:, 0]]
    if len(tri) == 0:
        return np.zeros((0, 3)), np.zeros(0, int)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    voxel = float(np.prod(spec.voxel_size(box.extents)) ** (1 / 3))
    count = int(np.ceil(per_voxel * area.sum() / voxel**2))
    if count == 0 or area.sum() <= 0:
        return tri[:, 0], lab
    which = rng.choice(len(tri), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[which]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    return pts, lab[which]


def crop_statistics(points: np.ndarray, labels: np.ndarray, box: OrientedBox,
                    spec: GridSpec = DEFAULT_GRID) -> dict:
    """Returns the statistics of one crop; points (N, 3) world (surface samples), labels (N,)
    OWN/FLOOR_L/WALL_L/OTHER_L."""
    from scipy.spatial import cKDTree

    local_all = box.world_to_box(points)
    coords = spec.to_continuous(local_all, box.extents)
    inside = np.all((coords >= 0) & (coords < spec.resolution), axis=1)
    local, lab = local_all[inside], labels[inside]
    n = max(len(local), 1)
    grid = voxelize_points(local, box.extents, spec).occupancy
    p = spec.padding
    inner = grid[p:-p or None, p:-p or None, p:-p or None]
    own = local[lab == OWN]
    ang = np.arctan2(own[:, 2], own[:, 0]) if len(own) else np.zeros(0)
    sectors = np.unique(np.floor((ang + np.pi) / (2 * np.pi) * 12).astype(int) % 12)
    noise = float("nan")
    if len(own) >= 20:
        k = min(12, len(own))
        _, nb = cKDTree(own).query(own, k=k)
        nbp = own[nb] - own[nb].mean(axis=1, keepdims=True)  # (M, k, 3)
        ev = np.linalg.eigvalsh(np.einsum("mki,mkj->mij", nbp, nbp) / k)
        noise = float(np.median(np.sqrt(np.maximum(ev[:, 0], 0))) * 1000)
    return {
        "occupied_share": float(inner.mean()),
        "coverage": float(len(sectors) / 12),
        "surface_noise_mm": noise,
        "floor_share": float(np.sum(lab == FLOOR_L) / n),
        "wall_share": float(np.sum(lab == WALL_L) / n),
        "other_share": float(np.sum(lab == OTHER_L) / n),
        "points": int(len(local)),
    }


def completeness(scan_occ: np.ndarray, clean_mesh, box_extents: np.ndarray,
                 spec: GridSpec = DEFAULT_GRID) -> float:
    """Returns the share of the clean instance's surface voxels with a scanned voxel within 1."""
    from scipy.ndimage import binary_dilation

    surf = voxelize_mesh(clean_mesh, spec, solid=False).occupancy
    near = binary_dilation(scan_occ, iterations=1)
    return float((surf & near).sum() / max(surf.sum(), 1))


def _summary(rows: list[dict]) -> dict:
    keys = [k for k in rows[0] if k not in ("points", "category")] if rows else []
    out = {}
    for k in keys:
        vals = np.array([r[k] for r in rows], float)
        vals = vals[np.isfinite(vals)]
        out[k] = {"median": float(np.median(vals)), "p25": float(np.percentile(vals, 25)),
                  "p75": float(np.percentile(vals, 75))} if len(vals) else None
    out["count"] = len(rows)
    return out


def real_statistics(scene_dir: Path) -> list[dict]:
    """Returns crop statistics of the furniture instances of a real ScanNet scene."""
    from readers.scannet import read_scene

    scene = read_scene(scene_dir)
    verts = np.asarray(scene.vertices, np.float64)
    inst = np.full(len(verts), -1)
    kind = np.full(len(verts), OTHER_L)
    rows = []
    objs = []
    for k, obj in enumerate(scene.instances):
        idx = np.asarray(obj.vertex_indices)
        label = str(obj.label).lower()
        inst[idx] = k
        if label == "floor":
            kind[idx] = FLOOR_L
        elif label == "wall":
            kind[idx] = WALL_L
        elif label in REAL_CATEGORIES:
            objs.append((k, obj))
    faces = np.asarray(scene.faces)
    for k, obj in objs:
        labels = np.where(inst == k, OWN, kind)
        pts, lab = surface_samples(verts, faces, labels, obj.box, seed=k)
        row = crop_statistics(pts, lab, obj.box)
        row["category"] = REAL_CATEGORIES[str(obj.label).lower()]
        rows.append(row)
    return rows


def simulated_statistics(debug: dict, records: list[dict], spec: GridSpec = DEFAULT_GRID) -> list[dict]:
    """Returns crop statistics of the objects of one simulated scene (`simulate_scene` debug)."""
    from synth.scans.room import CLUTTER, FLOOR, WALL

    verts, labels, room = debug["vertices"], debug["labels"], debug["room"]
    rows = []
    for obj, rec in zip(room.objects, records, strict=True):
        lab = np.select([labels == obj.index, labels == FLOOR, labels == WALL, labels == CLUTTER],
                        [OWN, FLOOR_L, WALL_L, OTHER_L], OTHER_L)
        pts, plab = surface_samples(verts, debug["faces"], lab, obj.box, spec, seed=obj.index)
        row = crop_statistics(pts, plab, obj.box, spec)
        occ = np.unpackbits(rec["occupancy"])[: spec.resolution**3].astype(bool).reshape(spec.shape)
        row["completeness"] = completeness(occ, obj.mesh_local, obj.box.extents, spec)
        row["category"] = obj.synset
        rows.append(row)
    return rows


# pictures -------------------------------------------------------------------------------------
def shade(vertices, faces, colors, pose, intr) -> np.ndarray:
    """Returns an RGB image (H, W, 3) uint8 of a mesh seen from `pose`, Lambert-shaded."""
    from synth.scans.sensor import render_depth

    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    depth, fid = render_depth(vertices, faces, intr, pose, far=20.0, cull_back=True)
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    view = pose[:3, 2]
    light = np.abs(n @ view) * 0.75 + 0.25
    fc = np.asarray(colors, float)[faces].mean(axis=1)[:, :3] if len(colors) == len(vertices) else np.asarray(colors, float)
    img = np.full(depth.shape + (3,), 255.0)
    ok = fid >= 0
    img[ok] = fc[fid[ok]] * light[fid[ok], None]
    return np.clip(img, 0, 255).astype(np.uint8)


# how PlacedObject.placement and .source read in a picture title
_PLACEMENT_WORDS = {"wall": "against a wall", "side": "beside another object", "free": "free-standing",
                    "tucked": "tucked under a table"}


def _object_title(pick: int, obj) -> str:
    from readers.shapenet import synset_name

    source = ("a fresh procedural model (not from the CAD database)" if obj.source == "fresh"
              else f"an altered database CAD ({obj.source.removeprefix('altered:')})")
    return (f"object {pick}: {synset_name(obj.synset)} ({obj.synset}), placed "
            f"{_PLACEMENT_WORDS.get(obj.placement, obj.placement)}; {source}")


def _crop_to_content(images: list[np.ndarray], margin: int = 8) -> list[np.ndarray]:
    """Returns the images cut to the one box holding every non-white pixel of any of them."""
    ink = np.any(np.stack([np.any(img < 250, axis=2) for img in images]), axis=0)
    rows, cols = np.flatnonzero(ink.any(axis=1)), np.flatnonzero(ink.any(axis=0))
    if not len(rows):
        return images
    r0, r1 = max(rows[0] - margin, 0), min(rows[-1] + margin + 1, ink.shape[0])
    c0, c1 = max(cols[0] - margin, 0), min(cols[-1] + margin + 1, ink.shape[1])
    return [img[r0:r1, c0:c1] for img in images]


def _voxel_axes(ax, occ: np.ndarray, color, title: str) -> None:
    # show in a Z-up view: box (x, y up, z) -> plot (x, -z, y)
    g = np.transpose(occ, (0, 2, 1))[:, ::-1, :]
    ax.voxels(g, facecolors=color, edgecolor=(0, 0, 0, 0.15), linewidth=0.2)
    ax.set_title(title, fontsize=9)
    ax.set_axis_off()
    ax.view_init(elev=25, azim=-60)


def make_pictures(debug: dict, records: list[dict], out_dir: Path, pick: int | None = None) -> dict:
    """Writes fused_scene.png, object_clean_vs_scanned.png and observed_mask.png into out_dir."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from synth.scans.sensor import Intrinsics, look_at

    out_dir.mkdir(parents=True, exist_ok=True)
    room = debug["room"]
    sx, sy, _ = room.size
    intr = Intrinsics(width=640, height=480, fx=420.0, fy=420.0, cx=319.5, cy=239.5)
    verts, faces = debug["vertices"], debug["faces"]
    from synth.scans.scene import _LABEL_COLORS, _object_color  # same colours as the PLY

    lab = debug["labels"]
    cols = np.array([_LABEL_COLORS.get(int(v)) or _object_color(int(v)) for v in np.unique(lab)], float)
    colors = cols[np.searchsorted(np.unique(lab), lab)]
    eye = np.array([sx * 0.5, -0.8 * sy, 4.2])
    pose = look_at(eye, np.array([sx / 2, sy / 2, 0.3]))
    img_scan = shade(verts, faces, colors, pose, intr)
    # the clean room from the same viewpoint
    fl = room.face_labels
    ucl = np.unique(fl)
    fcols = np.array([_LABEL_COLORS.get(int(v)) or _object_color(int(v)) for v in ucl], float)[np.searchsorted(ucl, fl)]
    img_clean = shade(room.vertices, room.faces, fcols, pose, intr)
    img_clean, img_scan = _crop_to_content([img_clean, img_scan])  # no white band around the room
    height, width = img_clean.shape[:2]
    panel, gap, title = 5.9, 0.1, 0.35  # inches: each picture's width, between them, above them
    fig_w, fig_h = 2 * panel + 3 * gap, panel * height / width + title + gap
    fig, axs = plt.subplots(1, 2, figsize=(fig_w, fig_h))
    fig.subplots_adjust(left=gap / fig_w, right=1 - gap / fig_w, bottom=gap / fig_h, top=1 - title / fig_h,
                        wspace=gap / panel)
    axs[0].imshow(img_clean)
    axs[0].set_title("clean room (input meshes)", fontsize=10)
    axs[1].imshow(img_scan)
    axs[1].set_title("fused scan (TSDF + marching cubes), colours = instance labels", fontsize=10)
    for a in axs:
        a.set_axis_off()
    fig.savefig(out_dir / "fused_scene.png", dpi=110)
    plt.close(fig)

    if pick is None:
        pick = int(np.argmax([o.box.volume() for o in room.objects]))
    obj, rec = room.objects[pick], records[pick]
    spec = GridSpec()
    r3 = spec.resolution**3
    occ = np.unpackbits(rec["occupancy"])[:r3].astype(bool).reshape(spec.shape)
    mask = np.unpackbits(rec["mask"])[:r3].astype(bool).reshape(spec.shape)
    clean = np.unpackbits(rec["clean_occ"])[:r3].astype(bool).reshape(spec.shape)
    fig = plt.figure(figsize=(12, 4.2))
    _voxel_axes(fig.add_subplot(1, 3, 1, projection="3d"), clean, (0.3, 0.5, 0.8, 0.9), "clean instance (solid 32^3)")
    _voxel_axes(fig.add_subplot(1, 3, 2, projection="3d"), occ, (0.85, 0.45, 0.2, 0.9), "scanned crop 32^3 (fused mesh in box)")
    ax = fig.add_subplot(1, 3, 3)
    ox = crop_points(verts, obj.box, spec)
    ax.scatter(ox[:, 0], ox[:, 1], s=0.3, c="k")
    ax.set_aspect("equal")
    ax.set_title("crop points, front view (box frame x-y)", fontsize=9)
    fig.suptitle(_object_title(pick, obj), fontsize=10)
    fig.tight_layout()
    fig.savefig(out_dir / "object_clean_vs_scanned.png", dpi=110)
    plt.close(fig)

    fig, axs = plt.subplots(2, 4, figsize=(12, 6.2))
    for k, y in enumerate(np.linspace(4, 27, 4).astype(int)):
        axs[0, k].imshow(mask[:, y, :].T, origin="lower", cmap="Greens", vmin=0, vmax=1.5)
        axs[0, k].contour(occ[:, y, :].T.astype(float), levels=[0.5], colors="r", linewidths=0.6)
        axs[0, k].set_title(f"mask, height slice y={y}", fontsize=8)
    for k, x in enumerate(np.linspace(4, 27, 4).astype(int)):
        axs[1, k].imshow(mask[x, :, :], origin="lower", cmap="Greens", vmin=0, vmax=1.5)
        axs[1, k].contour(occ[x, :, :].astype(float), levels=[0.5], colors="r", linewidths=0.6)
        axs[1, k].set_title(f"mask, side slice x={x}", fontsize=8)
    for a in axs.ravel():
        a.set_xticks([])
        a.set_yticks([])
    fig.suptitle(f"observed-space mask (green = seen, white = unobserved), red = scanned occupancy; "
                 f"{mask.mean():.0%} of the grid observed")
    fig.tight_layout()
    fig.savefig(out_dir / "observed_mask.png", dpi=100)
    plt.close(fig)
    return {"object": pick, "synset": obj.synset, "observed_share": float(mask.mean())}


def main(argv: list[str] | None = None) -> int:
    """Simulates a few default-preset scenes, writes pictures and side-by-side statistics."""
    from readers.shapenet import read_catalog
    from synth.scans.presets import CATEGORY_SYNSETS, PRESETS
    from synth.scans.scene import SceneJob, simulate_scene
    from synth.scans.simulate import check_database, scene_seed

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cads", required=True)
    ap.add_argument("--out", default="docs/scans")
    ap.add_argument("--scenes", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--real", default=str(Path(__file__).resolve().parents[2] / ".." / "shared" / "realdata" / "scannet" / "scene0000_00"))
    ap.add_argument("--pictures-only", action="store_true",
                    help="simulate only the first scene and write its pictures (stats.json untouched)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    cfg = PRESETS["default"]
    db = check_database(read_catalog(args.cads), "seen", cfg.min_models)
    db_paths = {s: [(e.cad_id, str(e.mesh_path)) for e in db[s]] for s in db}
    import tempfile

    sim_rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.scenes):
            job = SceneJob(f"scene{i:04d}_00", "train", scene_seed(args.seed, i), tuple(CATEGORY_SYNSETS),
                           cfg, "gt", tmp, db_paths)
            res = simulate_scene(job, keep_debug=True)
            if i == 0:
                pic = make_pictures(res.debug, res.objects, out)
                if args.pictures_only:
                    print(json.dumps(pic, sort_keys=True))
                    return 0
            sim_rows += simulated_statistics(res.debug, res.objects)
    try:
        real_rows = real_statistics(Path(args.real)) if Path(args.real).is_dir() else []
    except ImportError:  # readers.scannet not available
        real_rows = []
    stats = {"simulated": _summary(sim_rows), "real_scene0000_00": _summary(real_rows), "picture": pic}
    (out / "stats.json").write_text(json.dumps(stats, indent=2, sort_keys=True) + "\n")
    print(json.dumps(stats, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
