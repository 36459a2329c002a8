"""One simulated scene: room -> frames -> noisy depth -> TSDF -> mesh, files and object records.

`simulate_scene` is a pure function of its arguments (all randomness from the per-scene seed),
so the driver can run scenes in any order on any number of processes and get the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geometry import GridSpec, load_mesh, voxelize_mesh
from readers.ply import write_ply
from readers.scannet import write_aggregation, write_scene_info, write_segments
from synth.scans.crops import object_crop
from synth.scans.detector import perturb_box
from synth.scans.fusion import TSDFVolume
from synth.scans.presets import CATEGORY_SYNSETS, CATEGORY_WEIGHT, ScanConfig
from synth.scans.room import CLUTTER, FLOOR, WALL, Room, label_points, layout_room
from synth.scans.sensor import (
    absent_faces,
    apply_noise,
    perturb_pose,
    pixel_rays,
    render_depth,
    room_trajectory,
)
from synth.scans.sources import alter_mesh, fresh_mesh

SYNSET_NAMES = {v: k for k, v in CATEGORY_SYNSETS.items()}
_LABEL_COLORS = {FLOOR: (150, 140, 128), WALL: (205, 200, 190), CLUTTER: (110, 120, 150)}


@dataclass
class SceneJob:
    """Inputs of one scene (picklable for multiprocessing)."""

    scene_id: str
    split: str
    seed: int  # per-scene seed, derived by the driver from the run seed and the scene index
    categories: tuple[str, ...]  # names allowed in this scene
    config: ScanConfig
    boxes: str  # "gt" or "predicted"
    out_dir: str  # scans folder of the staging output
    database: dict[str, list[tuple[str, str]]] = field(default_factory=dict)  # synset -> (cad_id, mesh path)
    # synset -> (cad_id, mesh path): every object of these categories is one of these, altered
    sources: dict[str, list[tuple[str, str]]] = field(default_factory=dict)


@dataclass
class SceneResult:
    """What a scene gives back to the driver: object records (no meshes)."""

    scene_id: str
    split: str
    objects: list[dict]
    num_vertices: int
    num_faces: int
    debug: dict | None = None


def _object_color(index: int) -> tuple[int, int, int]:
    rng = np.random.default_rng(1000 + index)
    return tuple(int(c) for c in rng.integers(60, 230, 3))


def _choose_objects(job: SceneJob, rng: np.random.Generator) -> list[tuple[str, object, str]]:
    cfg = job.config
    n = int(rng.integers(cfg.objects[0], cfg.objects[1] + 1))
    names = list(job.categories)
    w = np.array([CATEGORY_WEIGHT.get(c, 1.0) for c in names])
    out = []
    for _ in range(n):
        synset = CATEGORY_SYNSETS[names[int(rng.choice(len(names), p=w / w.sum()))]]
        mesh = fresh_mesh(synset, rng)
        source = "fresh"
        pool = job.sources.get(synset) or job.database.get(synset, [])
        if synset in job.sources or (pool and rng.random() < cfg.altered_share):
            cad_id, path = pool[int(rng.integers(len(pool)))]
            mesh = alter_mesh(load_mesh(path), mesh.bounding_box.extents, rng)
            source = f"altered:{cad_id}"
        out.append((synset, mesh, source))
    return out


def scan_room(room: Room, cfg: ScanConfig, rng: np.random.Generator) -> tuple[TSDFVolume, np.ndarray]:
    """Returns the fused TSDF of a room scanned along a trajectory, and the poses (N, 4, 4)."""
    sx, sy, _ = room.size
    vol = TSDFVolume.create([-0.1, -0.1, -0.1], [sx + 0.1, sy + 0.1, cfg.volume_top],
                            cfg.voxel_size, cfg.trunc_voxels)
    poses = room_trajectory((sx, sy), cfg.frames, rng)
    normals = room.face_normals()
    rays = pixel_rays(cfg.intrinsics)
    absent = absent_faces(room.vertices, room.faces, cfg.noise, rng)
    for pose in poses:
        depth, fid = render_depth(room.vertices, room.faces, cfg.intrinsics, pose)
        depth = apply_noise(depth, fid, normals, pose, cfg.intrinsics, cfg.noise, rng, rays, absent)
        fused_pose = perturb_pose(pose, rng, *cfg.pose_sigma)
        vol.integrate(depth, cfg.intrinsics, fused_pose)
    return vol, poses


def simulate_scene(job: SceneJob, keep_debug: bool = False) -> SceneResult:
    """Simulates one scene, writes its ScanNet files, returns its object records."""
    cfg = job.config
    spec = GridSpec(cfg.resolution, cfg.padding)
    rng = np.random.default_rng(job.seed)
    objects = _choose_objects(job, rng)
    room = layout_room(objects, rng, cfg.room)
    vol, poses = scan_room(room, cfg, rng)
    verts, faces = vol.extract_mesh()
    labels = label_points(verts, room)
    # crops first: objects the scan did not see (hidden, out of view) are not annotated, as
    # in Scan2CAD; they stay in the mesh as unlabelled clutter
    box_rng = np.random.default_rng([job.seed, 1])  # predicted boxes: own stream
    kept, records = [], []
    for obj in room.objects:
        box = perturb_box(obj.box, box_rng) if job.boxes == "predicted" else obj.box
        crop = object_crop(verts, faces, vol, box, spec, seed=job.seed % (2**31) + obj.index)
        own = int(np.count_nonzero(labels == obj.index))
        if int(crop.occupancy.sum()) < cfg.min_crop_voxels or own < cfg.min_crop_voxels:
            labels[labels == obj.index] = CLUTTER
            continue
        new = len(kept)
        labels[labels == obj.index] = -100 - new  # temporary, renumbered below
        clean = voxelize_mesh(obj.mesh_local, spec, solid=True)
        records.append({
            "index": new, "synset": obj.synset, "source": obj.source,
            "placement": obj.placement,
            "gt_box": (obj.box.center.copy(), obj.box.extents.copy(), obj.box.rotation.copy()),
            "crop_box": (box.center.copy(), box.extents.copy(), box.rotation.copy()),
            "clean_occ": np.packbits(clean.occupancy.reshape(-1)), "clean_scale": clean.scale,
            "occupancy": np.packbits(crop.occupancy.reshape(-1)),
            "mask": np.packbits(crop.mask.reshape(-1)), "scale": crop.scale,
        })
        obj.index = new
        kept.append(obj)
    labels = np.where(labels <= -100, -100 - labels, labels)
    room.objects = kept
    colors = np.empty((len(verts), 4), np.uint8)
    colors[:, 3] = 255
    for lab in np.unique(labels):
        colors[labels == lab, :3] = _LABEL_COLORS.get(int(lab)) or _object_color(int(lab))

    scene_dir = Path(job.out_dir) / job.scene_id
    scene_dir.mkdir(parents=True, exist_ok=True)
    write_ply(scene_dir / f"{job.scene_id}_vh_clean_2.ply", verts, faces, colors)
    intr = cfg.intrinsics
    write_scene_info(scene_dir / f"{job.scene_id}.txt", intr.width, intr.height, intr.fx, intr.fy,
                     intr.cx, intr.cy, len(poses))
    # instance segments: one segment per label (objects, floor, wall; clutter unlabelled)
    seg_idx = np.where(labels >= 0, labels + 3, np.select([labels == FLOOR, labels == WALL], [0, 1], 2))
    segs_name = f"{job.scene_id}_vh_clean_2.0.010000.segs.json"
    write_segments(scene_dir / segs_name, job.scene_id, seg_idx)
    groups = []
    for obj in room.objects:
        groups.append({"id": obj.index, "objectId": obj.index, "segments": [obj.index + 3],
                       "label": SYNSET_NAMES.get(obj.synset, obj.synset)})
    n = len(room.objects)
    groups.append({"id": n, "objectId": n, "segments": [0], "label": "floor"})
    groups.append({"id": n + 1, "objectId": n + 1, "segments": [1], "label": "wall"})
    write_aggregation(scene_dir / f"{job.scene_id}.aggregation.json", job.scene_id, groups, segs_name,
                      app_id="cadret.synth")

    debug = None
    if keep_debug:
        debug = {"room": room, "volume": vol, "vertices": verts, "faces": faces,
                 "labels": labels, "poses": poses}
    return SceneResult(job.scene_id, job.split, records, len(verts), len(faces), debug)
