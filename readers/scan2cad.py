"""Scan2CAD ``full_annotations.json``: per scene its scan -> world transform, per object its
world box, CAD id and symmetry; with a ScanNet scene, the object crops (METHOD.md section 7).

A scene: ``id_scan``, ``trs`` {translation, rotation [qw, qx, qy, qz], scale} (scan -> Scan2CAD
world, Y-up), ``n_aligned_models``, ``aligned_models``. An aligned model: ``catid_cad``,
``id_cad``, ``sym``, ``trs`` (CAD -> world), ``bbox`` (half extents, CAD frame), ``center``
(CAD frame), ``keypoints_scan`` / ``keypoints_cad`` {n_keypoints, position (flat xyz)}.
World box = ``T R(q) S (center + bbox * [-1, 1]^3)``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cadret.atomic import atomic_write
from geometry.box import OrientedBox, quaternion_to_matrix
from geometry.crop import crop_points
from geometry.grid import DEFAULT_GRID, GridSpec, VoxelGrid
from geometry.voxelize import voxelize_points

SYMMETRIES = ("__SYM_NONE", "__SYM_ROTATE_UP_2", "__SYM_ROTATE_UP_4", "__SYM_ROTATE_UP_INF")


def trs_matrix(trs: Mapping[str, Any], name: str = "trs") -> np.ndarray:
    """Returns the (4, 4) matrix ``T R(q) S`` of a Scan2CAD {translation, rotation, scale}."""
    for key in ("translation", "rotation", "scale"):
        if key not in trs:
            raise ValueError(f"`{name}` lacks the key {key!r}")
    t = np.asarray(trs["translation"], dtype=np.float64)
    s = np.asarray(trs["scale"], dtype=np.float64)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError(f"`{name}.translation` must be 3 finite numbers, got {trs['translation']!r}")
    if s.shape != (3,) or not np.all(np.isfinite(s)) or np.any(s == 0):
        raise ValueError(f"`{name}.scale` must be 3 finite non-zero numbers, got {trs['scale']!r}")
    m = np.eye(4)
    m[:3, :3] = quaternion_to_matrix(trs["rotation"], f"{name}.rotation") * s[None, :]
    m[:3, 3] = t
    return m


def _keypoints(value: Any) -> np.ndarray:
    if not value:
        return np.zeros((0, 3))
    return np.asarray(value.get("position", []), dtype=np.float64).reshape(-1, 3)


@dataclass(frozen=True, eq=False)
class Scan2CADObject:
    """One aligned CAD model of a scene.

    Attributes:
        index: position in the scene's ``aligned_models``.
        catid_cad: ShapeNet synset of the CAD.
        id_cad: ShapeNet model id of the CAD.
        sym: one of ``SYMMETRIES``.
        trs: the raw CAD -> world {translation, rotation, scale}.
        bbox: (3,) half extents of the normalised CAD (CAD frame).
        center: (3,) centre of the CAD's box (CAD frame).
        box: the object's world box (``OrientedBox.from_scan2cad``).
        keypoints_scan: (K, 3) world keypoints on the scan.
        keypoints_cad: (K, 3) world keypoints on the CAD.
    """

    index: int
    catid_cad: str
    id_cad: str
    sym: str
    trs: dict
    bbox: np.ndarray
    center: np.ndarray
    box: OrientedBox
    keypoints_scan: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    keypoints_cad: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def cad_id(self) -> str:
        """``"<catid_cad>/<id_cad>"``, the catalog id."""
        return f"{self.catid_cad}/{self.id_cad}"

    def to_dict(self) -> dict:
        """Returns the JSON object of this aligned model."""
        return {
            "catid_cad": self.catid_cad,
            "id_cad": self.id_cad,
            "sym": self.sym,
            "trs": {k: [float(v) for v in self.trs[k]] for k in ("translation", "rotation", "scale")},
            "bbox": self.bbox.tolist(),
            "center": self.center.tolist(),
            "keypoints_scan": {"n_keypoints": len(self.keypoints_scan), "position": self.keypoints_scan.reshape(-1).tolist()},
            "keypoints_cad": {"n_keypoints": len(self.keypoints_cad), "position": self.keypoints_cad.reshape(-1).tolist()},
        }


@dataclass(frozen=True, eq=False)
class Scan2CADScene:
    """One annotated scan.

    Attributes:
        id_scan: ScanNet scene id.
        trs: the raw scan -> world {translation, rotation, scale}.
        objects: the aligned models, in file order.
    """

    id_scan: str
    trs: dict
    objects: list[Scan2CADObject]

    def scan_to_world(self) -> np.ndarray:
        """Returns the (4, 4) scan -> Scan2CAD world matrix."""
        return trs_matrix(self.trs, "trs")

    def to_dict(self) -> dict:
        """Returns the JSON object of this scene."""
        return {
            "id_scan": self.id_scan,
            "trs": {k: [float(v) for v in self.trs[k]] for k in ("translation", "rotation", "scale")},
            "n_aligned_models": len(self.objects),
            "aligned_models": [o.to_dict() for o in self.objects],
        }


def parse_object(raw: Mapping[str, Any], index: int, where: str = "") -> Scan2CADObject:
    """Returns the aligned model of one JSON object; raises ValueError naming the field."""
    for key in ("catid_cad", "id_cad", "trs", "bbox", "center"):
        if key not in raw:
            raise ValueError(f"{where}aligned_models[{index}] lacks `{key}`")
    sym = str(raw.get("sym", "__SYM_NONE"))
    if sym not in SYMMETRIES:
        raise ValueError(f"{where}aligned_models[{index}].sym {sym!r} is not one of {SYMMETRIES}")
    try:
        box = OrientedBox.from_scan2cad(raw["trs"], raw["bbox"], raw["center"])
    except ValueError as exc:
        raise ValueError(f"{where}aligned_models[{index}]: {exc}") from exc
    return Scan2CADObject(
        index=index,
        catid_cad=str(raw["catid_cad"]),
        id_cad=str(raw["id_cad"]),
        sym=sym,
        trs={k: list(raw["trs"][k]) for k in ("translation", "rotation", "scale")},
        bbox=np.asarray(raw["bbox"], dtype=np.float64),
        center=np.asarray(raw["center"], dtype=np.float64),
        box=box,
        keypoints_scan=_keypoints(raw.get("keypoints_scan")),
        keypoints_cad=_keypoints(raw.get("keypoints_cad")),
    )


def parse_annotations(data: Any, source: str = "annotations") -> list[Scan2CADScene]:
    """Returns the scenes of already-decoded ``full_annotations.json`` content."""
    if not isinstance(data, list):
        raise ValueError(f"{source}: expected a list of scenes, got {type(data).__name__}")
    scenes = []
    for i, raw in enumerate(data):
        if not isinstance(raw, Mapping) or "id_scan" not in raw or "trs" not in raw:
            raise ValueError(f"{source}: scene {i} lacks `id_scan` or `trs`")
        where = f"{source}: scene {raw['id_scan']} "
        trs_matrix(raw["trs"], f"{raw['id_scan']}.trs")  # validates
        models = raw.get("aligned_models", [])
        objects = [parse_object(m, j, where) for j, m in enumerate(models)]
        n = raw.get("n_aligned_models", len(objects))
        if int(n) != len(objects):
            raise ValueError(f"{where}says n_aligned_models={n} but has {len(objects)}")
        scenes.append(
            Scan2CADScene(
                id_scan=str(raw["id_scan"]),
                trs={k: list(raw["trs"][k]) for k in ("translation", "rotation", "scale")},
                objects=objects,
            )
        )
    return scenes


def read_annotations(path: str | os.PathLike) -> list[Scan2CADScene]:
    """Returns the scenes of a Scan2CAD ``full_annotations.json``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: malformed JSON or a missing / invalid field (names the file and field).
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not valid JSON ({exc})") from exc
    return parse_annotations(data, str(p))


def annotation_for_box(
    box_world: OrientedBox,
    catid_cad: str,
    id_cad: str,
    cad_center: Sequence[float],
    cad_extents: Sequence[float],
    sym: str = "__SYM_NONE",
) -> dict:
    """Returns the aligned-model JSON object that puts a CAD's box onto ``box_world``.

    The CAD box (centre ``cad_center``, full extents ``cad_extents``, CAD frame) is scaled per
    axis, rotated and translated so that ``OrientedBox.from_scan2cad`` gives ``box_world`` back.
    """
    c = np.asarray(cad_center, dtype=np.float64)
    half = np.asarray(cad_extents, dtype=np.float64) / 2.0
    scale = box_world.extents / (2.0 * half)
    translation = box_world.center - box_world.rotation @ (scale * c)
    return {
        "catid_cad": catid_cad,
        "id_cad": id_cad,
        "sym": sym,
        "trs": {
            "translation": translation.tolist(),
            "rotation": box_world.quaternion().tolist(),
            "scale": scale.tolist(),
        },
        "bbox": half.tolist(),
        "center": c.tolist(),
        "keypoints_scan": {"n_keypoints": 0, "position": []},
        "keypoints_cad": {"n_keypoints": 0, "position": []},
    }


def write_annotations(path: str | os.PathLike, scenes: Sequence[Scan2CADScene | Mapping]) -> None:
    """Writes scenes (dataclasses or JSON-ready dicts) as ``full_annotations.json``, atomically.

    The content is validated by parsing it back before anything is written.
    """
    data = [s.to_dict() if isinstance(s, Scan2CADScene) else dict(s) for s in scenes]
    for scene in data:
        scene.setdefault("n_aligned_models", len(scene.get("aligned_models", [])))
    parse_annotations(data, str(path))
    text = json.dumps(data, indent=1, sort_keys=True)
    with atomic_write(path, "w") as handle:
        handle.write(text + "\n")


@dataclass(frozen=True, eq=False)
class ObjectCrop:
    """The scan part inside one annotated object's box.

    Attributes:
        object: the annotation.
        points: (M, 3) scan points in the object's box frame, inside the padded box.
        grid: their occupancy (``VoxelGrid``; ``is_empty`` when no point fell in the box).
    """

    object: Scan2CADObject
    points: np.ndarray
    grid: VoxelGrid


def object_crops(
    annotation: Scan2CADScene, scan_points: np.ndarray, spec: GridSpec = DEFAULT_GRID
) -> list[ObjectCrop]:
    """Returns the crop of every annotated object of a scene.

    Args:
        annotation: the scene's annotation.
        scan_points: (N, 3) scan points in the scan's own frame (ScanNet file coordinates,
            i.e. ``read_scene(..., aligned=False).vertices``); ``annotation.trs`` takes them
            to the Scan2CAD world where the object boxes live.
        spec: grid resolution and padding.
    """
    pts = np.asarray(scan_points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"`scan_points` must have shape (N, 3), got {pts.shape}")
    m = annotation.scan_to_world()
    world = pts @ m[:3, :3].T + m[:3, 3]  # (N, 3)
    crops = []
    for obj in annotation.objects:
        local = crop_points(world, obj.box, spec)
        crops.append(ObjectCrop(obj, local, voxelize_points(local, obj.box.extents, spec)))
    return crops
