"""Realism evidence: the sim-to-real report (`cadret synth realism`) and pictures.

The report compares the instance crops of a real ScanNet scene with simulated crops of the
same categories, every figure computed by the same code on both sides, from labelled
area-weighted surface samples of the mesh in the padded crop box (2 per crop-voxel face area,
as the training crops, so the figures do not depend on how finely each mesh is tessellated).
Labels per sample: the object itself, floor, wall, another annotated object, unannotated.
Boxes: real = `readers.scannet.minimal_area_box` of the instance's points (the box fitting of
the real-data check); simulated = the ground-truth box the training crops use ("gt") and the
same minimal-area fit to the object's fused-mesh vertices, down to the floor when it stands on
it as a real segment does ("fitted", `synth.scans.repredict.segment_box`).

Statistics per crop (precise definitions in docs/SCANS.md, "Sim-to-real"):
- occupancy share: occupied voxels of the crop grid / voxels of the inner (unpadded) box;
- surface completeness: over the 4 sides and the top of the inner box, the share of the own
  object's silhouette on that face covered by own voxels in the half of the box next to it;
- clutter share: samples on anything but the object, the floor and the walls / all samples
  (split into annotated neighbours and unannotated surface);
- point density: vertices of the object's own mesh faces per m^2 of their area;
- box tightness: mean over the 3 box axes of the 1-99 percentile span of the own samples / extent;
- also azimuth coverage, surface noise, floor and wall shares, the box bottom's height above
  the floor (m), and (simulated only) completeness against the clean instance, which validates
  the completeness proxy.
The domain classifier (`synth.scans.domain_classifier`) gives the AUC of telling real from
simulated grids.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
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

OWN, FLOOR_L, WALL_L, OTHER_L, UNANNOTATED_L = 0, 1, 2, 3, 4
FLOOR_BAND = 0.04  # m above the floor: the simulator's floor label band (`room.label_points`)
STATISTICS = ("occupied_share", "surface_completeness", "clutter_share", "neighbour_share",
              "unannotated_share", "point_density", "box_tightness", "coverage", "surface_noise_mm",
              "floor_share", "wall_share", "completeness_vs_clean", "bottom_above_floor")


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


def surface_completeness(own: np.ndarray) -> float:
    """Returns the half-box silhouette completeness of an own-object inner grid (r, r, r) bool [x, y up, z].

    For each of the faces -x, +x, -z, +z and +y (the bottom rests on the floor, never seen):
    the silhouette is the projection of all own voxels onto the face, the near part the
    projection of the own voxels in the half of the box next to the face; the face scores
    |near| / |silhouette|. The mean over the faces with a silhouette: 1 for a closed convex
    surface, lower where a side was never scanned (the far half then fills no silhouette cell
    from that side). NaN without own voxels.
    """
    own = np.asarray(own, bool)
    terms = []
    for axis, sides in ((0, (0, 1)), (2, (0, 1)), (1, (1,))):
        n = own.shape[axis]
        sil = own.any(axis=axis)
        if not sil.any():
            continue
        for side in sides:
            half = np.take(own, np.arange(n // 2, n) if side else np.arange(n - n // 2), axis=axis)
            terms.append(float(half.any(axis=axis).sum() / sil.sum()))
    return float(np.mean(terms)) if terms else float("nan")


def crop_statistics(points: np.ndarray, labels: np.ndarray, box: OrientedBox,
                    spec: GridSpec = DEFAULT_GRID) -> dict:
    """Returns the statistics of one crop; points (N, 3) world (surface samples), labels (N,)
    OWN / FLOOR_L / WALL_L / OTHER_L / UNANNOTATED_L."""
    from scipy.spatial import cKDTree

    local_all = box.world_to_box(points)
    coords = spec.to_continuous(local_all, box.extents)
    inside = np.all((coords >= 0) & (coords < spec.resolution), axis=1)
    local, lab = local_all[inside], labels[inside]
    n = max(len(local), 1)
    p = spec.padding
    inner = (slice(p, spec.resolution - p),) * 3
    grid = voxelize_points(local, box.extents, spec).occupancy
    own = local[lab == OWN]
    own_grid = voxelize_points(own, box.extents, spec).occupancy[inner]
    ang = np.arctan2(own[:, 2], own[:, 0]) if len(own) else np.zeros(0)
    sectors = np.unique(np.floor((ang + np.pi) / (2 * np.pi) * 12).astype(int) % 12)
    noise = float("nan")
    if len(own) >= 20:
        k = min(12, len(own))
        _, nb = cKDTree(own).query(own, k=k)
        nbp = own[nb] - own[nb].mean(axis=1, keepdims=True)  # (M, k, 3)
        ev = np.linalg.eigvalsh(np.einsum("mki,mkj->mij", nbp, nbp) / k)
        noise = float(np.median(np.sqrt(np.maximum(ev[:, 0], 0))) * 1000)
    tight = float("nan")
    if len(own) >= 2:
        span = np.percentile(own, 99, axis=0) - np.percentile(own, 1, axis=0)
        tight = float(np.mean(span / box.extents))
    other, unann = np.sum(lab == OTHER_L) / n, np.sum(lab == UNANNOTATED_L) / n
    return {
        "occupied_share": float(grid[inner].mean()),
        "surface_completeness": surface_completeness(own_grid),
        "clutter_share": float(other + unann),
        "neighbour_share": float(other),
        "unannotated_share": float(unann),
        "box_tightness": tight,
        "coverage": float(len(sectors) / 12),
        "surface_noise_mm": noise,
        "floor_share": float(np.sum(lab == FLOOR_L) / n),
        "wall_share": float(np.sum(lab == WALL_L) / n),
        "points": int(len(local)),
    }


def point_density(vertices: np.ndarray, faces: np.ndarray, own: np.ndarray) -> float:
    """Returns the vertices per m^2 of the mesh faces whose 3 vertices are the object's (`own` (V,) bool)."""
    f = faces[own[faces].all(axis=1)]
    if len(f) == 0:
        return float("nan")
    tri = vertices[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    return float(len(np.unique(f)) / area) if area > 0 else float("nan")


def completeness(scan_occ: np.ndarray, clean_mesh, box_extents: np.ndarray,
                 spec: GridSpec = DEFAULT_GRID) -> float:
    """Returns the share of the clean instance's surface voxels with a scanned voxel within 1."""
    from scipy.ndimage import binary_dilation

    surf = voxelize_mesh(clean_mesh, spec, solid=False).occupancy
    near = binary_dilation(scan_occ, iterations=1)
    return float((surf & near).sum() / max(surf.sum(), 1))


@dataclass
class RealismCrop:
    """One crop of the report: where it comes from, its box kind, grid and statistics."""

    domain: str  # "real" or "simulated"
    box_kind: str  # "fitted" (minimal-area box of the instance's points) or "gt"
    synset: str
    key: str
    occupancy: np.ndarray  # (R, R, R) bool, the crop exactly as the encoder would see it
    stats: dict = field(default_factory=dict)
    instance_occupancy: np.ndarray | None = None  # the same box, the instance's own faces only


def instance_crop(vertices, faces, vertex_labels, box: OrientedBox, spec: GridSpec, seed: int) -> np.ndarray:
    """Returns the crop grid of ``box`` cut from the faces whose three vertices are the instance's
    (``OWN``): the object as a segmented query sends it, without floor, walls or neighbours."""
    from geometry.mesh import faces_within
    from synth.scans.crops import object_crop

    own = faces_within(faces, vertex_labels == OWN)
    return np.asarray(object_crop(vertices, own, None, box, spec, seed=seed).occupancy, bool)


def _crop(vertices, faces, vertex_labels, box: OrientedBox, spec: GridSpec, seed: int,
          occupancy: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Returns (grid, statistics) of one box: the grid is the training crop (`crops.object_crop`)."""
    from synth.scans.crops import object_crop

    if occupancy is None:
        occupancy = object_crop(vertices, faces, None, box, spec, seed=seed).occupancy
    pts, lab = surface_samples(vertices, faces, vertex_labels, box, spec, seed=seed)
    row = crop_statistics(pts, lab, box, spec)
    row["point_density"] = point_density(vertices, faces, vertex_labels == OWN)
    return np.asarray(occupancy, bool), row


def real_crops(scene_dir: Path, label_tsv: Path, synsets: set[str],
               spec: GridSpec = DEFAULT_GRID) -> tuple[list[RealismCrop], list[dict]]:
    """Returns the crops of a real ScanNet scene's instances whose label maps (through
    `scannetv2-labels.combined.tsv`) to one of `synsets`, and the instances left out.

    Unannotated vertices within `FLOOR_BAND` of the floor (median height of the floor
    instances) are floor, as the simulator labels its floor; the others are unannotated.
    """
    from readers.scannet import read_label_map, read_scene

    scene = read_scene(scene_dir)
    labels = read_label_map(label_tsv)
    squashed = {k.replace(" ", "").lower(): v for k, v in labels.items()}  # "trashcan"
    verts, faces = np.asarray(scene.vertices, np.float64), np.asarray(scene.faces, np.int64)
    inst = np.full(len(verts), -1)
    kind = np.full(len(verts), UNANNOTATED_L)
    for k, obj in enumerate(scene.instances):
        idx = np.asarray(obj.vertex_indices)
        inst[idx] = k
        kind[idx] = {"floor": FLOOR_L, "wall": WALL_L}.get(str(obj.label).lower(), OTHER_L)
    floor_z = np.median(verts[kind == FLOOR_L, 2]) if np.any(kind == FLOOR_L) else verts[:, 2].min()
    kind[(inst < 0) & (verts[:, 2] < floor_z + FLOOR_BAND)] = FLOOR_L
    crops, skipped = [], []
    for k, obj in enumerate(scene.instances):
        label = str(obj.label)
        synset = labels.get(label) or squashed.get(label.replace(" ", "").lower())
        if synset not in synsets:
            if label.lower() not in ("floor", "wall"):
                skipped.append({"object_id": obj.object_id, "label": label, "synset": synset})
            continue
        vertex_labels = np.where(inst == k, OWN, kind)
        occ, row = _crop(verts, faces, vertex_labels, obj.box, spec, seed=0)
        row["bottom_above_floor"] = float(obj.box.center[2] - obj.box.extents[1] / 2 - floor_z)
        crops.append(RealismCrop("real", "fitted", synset, f"{scene.scene_id}:{obj.object_id} {label}", occ, row,
                                 instance_crop(verts, faces, vertex_labels, obj.box, spec, seed=0)))
    return crops, skipped


def simulated_crops(job, spec: GridSpec = DEFAULT_GRID, fitted_bottom: str = "floor") -> list[RealismCrop]:
    """Simulates one scene (`scene.SceneJob`) and returns each annotated object's crops in its
    ground-truth box and in the minimal-area box fitted to its fused-mesh vertices, reaching the
    floor as a real segment's does (`repredict.segment_box`)."""
    from synth.scans.repredict import segment_box
    from synth.scans.room import CLUTTER, FLOOR, WALL
    from synth.scans.scene import simulate_scene

    res = simulate_scene(job, keep_debug=True)
    verts, faces, labels = res.debug["vertices"], res.debug["faces"], res.debug["labels"]
    out = []
    for obj, rec in zip(res.debug["room"].objects, res.objects, strict=True):
        lab = np.select([labels == obj.index, labels == FLOOR, labels == WALL, labels == CLUTTER],
                        [OWN, FLOOR_L, WALL_L, UNANNOTATED_L], OTHER_L)
        seed = job.seed % (2**31) + obj.index
        r3 = spec.resolution**3
        gt_occ = np.unpackbits(rec["occupancy"])[:r3].astype(bool).reshape(spec.shape)
        fitted = segment_box(verts[labels == obj.index], fitted_bottom)
        for kind, box, occ in (("gt", obj.box, gt_occ), ("fitted", fitted, None)):
            grid, row = _crop(verts, faces, lab, box, spec, seed, occupancy=occ)
            row["bottom_above_floor"] = float(box.center[2] - box.extents[1] / 2)  # the floor is z = 0
            row["completeness_vs_clean"] = (completeness(gt_occ, obj.mesh_local, obj.box.extents, spec)
                                            if kind == "gt" else float("nan"))
            own = instance_crop(verts, faces, lab, box, spec, seed) if kind == "fitted" else None
            out.append(RealismCrop("simulated", kind, obj.synset, f"{job.scene_id}:{rec['index']}", grid, row, own))
    return out


def height_profile(grids: list[np.ndarray]) -> list[float]:
    """Returns the mean occupied share of each layer of the up axis (grid axis 1, bottom first)
    over the (R, R, R) grids."""
    return [round(float(v), 4) for v in np.mean([np.asarray(g, bool).mean(axis=(0, 2)) for g in grids], axis=0)]


def _summary(rows: list[dict]) -> dict:
    out = {}
    for k in STATISTICS:
        vals = np.array([r.get(k, np.nan) for r in rows], float)
        vals = vals[np.isfinite(vals)]
        out[k] = {"median": float(np.median(vals)), "p25": float(np.percentile(vals, 25)),
                  "p75": float(np.percentile(vals, 75))} if len(vals) else None
    out["count"] = len(rows)
    return out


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




def _scatter_axes(ax, occ: np.ndarray, cmap: str, title: str) -> None:
    # occupied voxel centres as points (fast, unlike Axes3D.voxels); Z-up view: box (x, y up, z) -> (x, -z, y)
    idx = np.argwhere(occ)
    ax.scatter(idx[:, 0], -idx[:, 2], idx[:, 1], c=idx[:, 1], cmap=cmap, s=4, marker="s", depthshade=True,
               vmin=-8, vmax=occ.shape[1])
    r = occ.shape[0]
    ax.set_xlim(0, r)
    ax.set_ylim(-r, 0)
    ax.set_zlim(0, r)
    ax.set_box_aspect((1, 1, 1))
    ax.set_title(title, fontsize=7)
    ax.set_axis_off()
    ax.view_init(elev=25, azim=-60)


def crops_figure(real: list[RealismCrop], sim: list[RealismCrop], path: Path, per_side: int = 2) -> Path:
    """Writes real (left, blue) and simulated (right, orange, fitted boxes) crops side by side, one row per category."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from synth.scans.scene import SYNSET_NAMES

    cats = sorted({c.synset for c in real}, key=lambda s: (-sum(c.synset == s for c in real), s))
    fig = plt.figure(figsize=(2.6 * 2 * per_side, 2.5 * len(cats)))
    for row, syn in enumerate(cats):
        sides = (("real", [c for c in real if c.synset == syn], "Blues"),
                 ("sim", [c for c in sim if c.synset == syn], "Oranges"))
        for s, (tag, items, cmap) in enumerate(sides):
            for j, c in enumerate(items[:per_side]):
                ax = fig.add_subplot(len(cats), 2 * per_side, row * 2 * per_side + s * per_side + j + 1,
                                     projection="3d")
                st = c.stats
                _scatter_axes(ax, c.occupancy, cmap,
                              f"{tag} {SYNSET_NAMES.get(syn, syn)} {c.key}\n"
                              f"occ {st['occupied_share']:.2f} compl {st['surface_completeness']:.2f} "
                              f"clutter {st['clutter_share']:.2f}")
    fig.suptitle("32^3 crops: real ScanNet scene0000_00 (blue, minimal-area boxes) | simulated (orange, "
                 "same box fitting)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _subsample(sim: list[RealismCrop], counts: dict[str, int], per_real: int, seed: int) -> list[str]:
    """Returns the keys of at most per_real x (real count) simulated objects per category (seeded)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7]))
    keys = []
    for syn in sorted(counts):
        cands = sorted({c.key for c in sim if c.synset == syn})
        take = min(len(cands), per_real * counts[syn])
        keys += [cands[i] for i in np.sort(rng.choice(len(cands), size=take, replace=False))]
    return keys


def run_report(cads: str | Path, realdata: str | Path, scenes: int = 24, seed: int = 0,
               preset: str = "default", per_real: int = 4, workers: int = 1,
               figures: str | Path | None = None, k: int = 5, repeats: int = 4, pictures: bool = False,
               fitted_bottom: str = "floor") -> dict:
    """Returns the sim-to-real report: statistics of real and simulated crops of the same
    categories, per category, and the domain classifier's AUC (real vs simulated).

    figures: folder for `crops_real_vs_sim_<preset>.png`; with `pictures`, also the scene
    pictures of `make_pictures` (fused_scene.png, ...) of scene 0 of the seen protocol.
    fitted_bottom: the simulated fitted boxes' bottom (`repredict.segment_box`)."""
    if pictures and figures is None:
        raise ValueError("`pictures` needs a `figures` folder")
    import tempfile
    from functools import partial

    from cadret.pool import worker_pool
    from readers.shapenet import read_catalog
    from synth.scans.domain_classifier import domain_auc
    from synth.scans.presets import CATEGORY_SYNSETS, PRESETS
    from synth.scans.scene import SYNSET_NAMES, SceneJob
    from synth.scans.simulate import check_database, scene_seed

    if preset not in PRESETS:
        raise ValueError(f"`preset` must be one of {sorted(PRESETS)}, got {preset!r}")
    for name, value in (("scenes", scenes), ("per_real", per_real), ("workers", workers)):
        if int(value) < 1:
            raise ValueError(f"`{name}` must be >= 1, got {value}")
    realdata = Path(realdata)
    scene_dir = realdata / "scannet" / "scene0000_00"
    if not scene_dir.is_dir():
        raise ValueError(f"`realdata`: no ScanNet scene at {scene_dir}")
    cfg = PRESETS[preset]
    spec = GridSpec(cfg.resolution, cfg.padding)
    real, skipped = real_crops(scene_dir, realdata / "scannet" / "meta" / "scannetv2-labels.combined.tsv",
                               set(CATEGORY_SYNSETS.values()), spec)
    counts: dict[str, int] = {}
    for c in real:
        counts[c.synset] = counts.get(c.synset, 0) + 1
    names = tuple(SYNSET_NAMES[s] for s in sorted(counts))
    db = check_database(read_catalog(cads), "seen", cfg.min_models)
    db_paths = {s: [(e.cad_id, str(e.mesh_path)) for e in db[s]] for s in db}
    sim: list[RealismCrop] = []
    with tempfile.TemporaryDirectory() as tmp:
        jobs = [SceneJob(f"scene{i:04d}_00", "train", scene_seed(seed, i), names, cfg, "gt", tmp, db_paths)
                for i in range(scenes)]
        if workers > 1:
            with worker_pool(workers) as pool:
                for part in pool.imap(partial(simulated_crops, spec=spec, fitted_bottom=fitted_bottom), jobs):
                    sim += part
        else:
            for job in jobs:
                sim += simulated_crops(job, spec, fitted_bottom)
    keep = set(_subsample(sim, counts, per_real, seed))
    sim = [c for c in sim if c.key in keep]
    by_kind = {kind: [c for c in sim if c.box_kind == kind] for kind in ("gt", "fitted")}
    real_grids = np.stack([c.occupancy for c in real])
    report: dict = {
        "scene": "scene0000_00", "preset": preset, "scenes": scenes, "seed": seed, "per_real": per_real,
        "categories": {SYNSET_NAMES[s]: {"real": n, "simulated": sum(c.synset == s for c in by_kind["gt"])}
                       for s, n in sorted(counts.items())},
        "real_left_out": skipped,
        "real": _summary([c.stats for c in real]),
        "simulated_gt": _summary([c.stats for c in by_kind["gt"]]),
        "simulated_fitted": _summary([c.stats for c in by_kind["fitted"]]),
        "per_category": {}, "auc": {},
    }
    for s in sorted(counts):
        report["per_category"][SYNSET_NAMES[s]] = {
            side: {m: _median([c.stats for c in rows if c.synset == s], m) for m in STATISTICS[:7]}
            for side, rows in (("real", real), ("simulated_fitted", by_kind["fitted"]))}
    for kind, rows in by_kind.items():
        report["auc"][f"real_vs_simulated_{kind}"] = domain_auc(
            real_grids, np.stack([c.occupancy for c in rows]), k=k, repeats=repeats, seed=seed).to_dict()
    # the gap that is left once neither side holds anything but the instance
    report["auc"]["real_vs_simulated_fitted_instance_crops"] = domain_auc(
        np.stack([c.instance_occupancy for c in real]),
        np.stack([c.instance_occupancy for c in by_kind["fitted"]]), k=k, repeats=repeats, seed=seed).to_dict()
    # where along the up axis each side's voxels lie: the floor's layer, the weight of the tops
    report["height_profile"] = {
        name: height_profile([getattr(c, attr) for c in rows])
        for name, rows, attr in (("real", real, "occupancy"), ("simulated_gt", by_kind["gt"], "occupancy"),
                                 ("simulated_fitted", by_kind["fitted"], "occupancy"),
                                 ("real_instance", real, "instance_occupancy"),
                                 ("simulated_fitted_instance", by_kind["fitted"], "instance_occupancy"))}
    # the classifier's floor at this sample size: two halves of the same simulated set
    fit = by_kind["fitted"]
    half = np.random.default_rng(np.random.SeedSequence([int(seed), 8])).permutation(len(fit))
    a = [fit[i] for i in half[: len(fit) // 2]]
    b = [fit[i] for i in half[len(fit) // 2:]]
    report["auc"]["simulated_vs_simulated_fitted"] = domain_auc(
        np.stack([c.occupancy for c in a]), np.stack([c.occupancy for c in b]), k=k, repeats=repeats,
        seed=seed).to_dict()
    sims = [c.stats for c in by_kind["gt"]]
    x = np.array([r["surface_completeness"] for r in sims])
    y = np.array([r["completeness_vs_clean"] for r in sims])
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() >= 3:
        from scipy.stats import spearmanr

        report["completeness_proxy_spearman"] = float(spearmanr(x[ok], y[ok]).statistic)
    if figures is not None:  # last: the figures are the slow part
        report["figure"] = str(crops_figure(real, by_kind["fitted"], Path(figures) / f"crops_real_vs_sim_{preset}.png"))
    if pictures:
        report["pictures"] = scene_pictures(cads, figures, seed=seed, preset=preset)
    return report


def scene_pictures(cads: str | Path, figures: str | Path, seed: int = 0, preset: str = "default") -> dict:
    """Simulates scene 0 of the seen protocol and writes its `make_pictures` into `figures`."""
    import tempfile

    from readers.shapenet import read_catalog
    from synth.scans.presets import CATEGORY_SYNSETS, PRESETS
    from synth.scans.scene import SceneJob, simulate_scene
    from synth.scans.simulate import check_database, scene_seed

    cfg = PRESETS[preset]
    db = check_database(read_catalog(cads), "seen", cfg.min_models)
    db_paths = {s: [(e.cad_id, str(e.mesh_path)) for e in db[s]] for s in db}
    with tempfile.TemporaryDirectory() as tmp:
        job = SceneJob("scene0000_00", "train", scene_seed(seed, 0), tuple(CATEGORY_SYNSETS), cfg, "gt", tmp, db_paths)
        res = simulate_scene(job, keep_debug=True)
        return make_pictures(res.debug, res.objects, Path(figures))


def _median(rows: list[dict], key: str) -> float | None:
    vals = np.array([r.get(key, np.nan) for r in rows], float)
    vals = vals[np.isfinite(vals)]
    return float(np.median(vals)) if len(vals) else None


def markdown(report: dict) -> str:
    """Returns the report as Markdown: statistics, per category, classifier AUCs."""
    def cell(side: dict, key: str) -> str:
        v = side.get(key)
        if v is None:
            return "n/a"
        f = ".0f" if key == "point_density" else ".3f"
        return f"{v['median']:{f}} [{v['p25']:{f}}-{v['p75']:{f}}]"

    real, gt, fit = report["real"], report["simulated_gt"], report["simulated_fitted"]
    lines = [f"## Sim-to-real: {report['scene']} vs preset `{report['preset']}` ({report['scenes']} scenes, "
             f"seed {report['seed']})", "",
             "categories (real / simulated): " + ", ".join(
                 f"{n} {v['real']}/{v['simulated']}" for n, v in report["categories"].items()), "",
             f"| statistic, median [p25-p75] | real ({real['count']}) | simulated, fitted box ({fit['count']}) "
             f"| simulated, gt box ({gt['count']}) |", "|---|---|---|---|"]
    lines += [f"| {k} | {cell(real, k)} | {cell(fit, k)} | {cell(gt, k)} |" for k in STATISTICS]
    lines += ["", "| domain classifier | AUC mean +- std over folds |", "|---|---|"]
    for name, a in report["auc"].items():
        lines.append(f"| {name} ({a['a_count']} vs {a['b_count']}, {a['k']}-fold x {a['repeats']}) | "
                     f"{a['mean']:.3f} +- {a['std']:.3f} |")
    if "height_profile" in report:
        lines += ["", "occupied share per layer of the up axis, bottom (padding 0-1) to top (%):", ""]
        lines += [f"- {name}: " + " ".join(f"{100 * v:.0f}" for v in prof)
                  for name, prof in report["height_profile"].items()]
    if "completeness_proxy_spearman" in report:
        lines += ["", f"surface completeness vs completeness against the clean instance (simulated, "
                      f"gt boxes): Spearman {report['completeness_proxy_spearman']:.2f}"]
    keys = STATISTICS[:7]
    lines += ["", "| category (real / sim) | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for name, sides in report["per_category"].items():
        r, s = sides["real"], sides["simulated_fitted"]
        lines.append(f"| {name} | " + " | ".join(
            ("-" if r[k] is None else f"{r[k]:.2f}" if k != "point_density" else f"{r[k]:.0f}") + " / " +
            ("-" if s[k] is None else f"{s[k]:.2f}" if k != "point_density" else f"{s[k]:.0f}") for k in keys) + " |")
    return "\n".join(lines) + "\n"


def run_cli(args: argparse.Namespace) -> int:
    """`cadret synth realism`: prints the Markdown report, writes JSON and the pictures."""
    from cadret.atomic import SHARED, write_text_atomic

    if args.pictures_only:
        if args.figures is None:
            raise ValueError("`--pictures-only` needs `--figures`")
        print(json.dumps(scene_pictures(args.cads, args.figures, seed=args.seed, preset=args.preset), sort_keys=True))
        return 0
    report = run_report(args.cads, args.realdata, scenes=args.scenes, seed=args.seed, preset=args.preset,
                        per_real=args.per_real, workers=args.workers, figures=args.figures,
                        pictures=args.pictures, fitted_bottom=args.fitted_bottom)
    if args.json:
        write_text_atomic(Path(args.json), json.dumps(report, indent=2, sort_keys=True) + "\n", permissions=SHARED)
    print(markdown(report), end="")
    return 0
