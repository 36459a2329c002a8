"""The evaluation benchmark in memory: test queries, their ground truth, the CAD database.

Loading is split in two so that bad input fails before any heavy work:
:func:`check_inputs` reads only small files (splits, the crop file header, the ground truth,
the CAD catalog) and raises ``ValueError`` for every problem it can see; :func:`load_benchmark`
then voxelises (or reads from the cache) the whole CAD database with the training pipeline's
loader (``model.data.load_cad_database``), so evaluation sees the very grids training saw.

Ground truth is read here from ``<scans>/evaluation.json`` for the *test* split only; the
supervised baseline that needs train-split associations reads them itself, explicitly
(:func:`read_ground_truth` with the train keys), and no other method ever receives them.
Every file is read through ``readers`` (crop files, ground truth, the CAD catalog).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from readers.crops import ScanCrops, crop_path, read_crop_keys, read_crops
from readers.scans_manifest import box_kind
from readers.shapenet import read_metric_extents_of
from readers.splits import Splits, read_splits, splits_path


@dataclass
class Benchmark:
    """Test queries with ground truth and the CAD database, as index-aligned arrays.

    cad_ids: (C,) "<synset>/<model_id>", sorted.  cad_categories: (C,) synsets.
    cad_occupancy: (C, R, R, R) bool.  cad_scale: (C, 3) float32.
    queries: the test split's crops.  ground_truth: Q lists of 1-3 ranked CAD row indices.
    """

    protocol: str
    boxes: str
    resolution: int
    scans_dir: Path
    cads_dir: Path
    cad_ids: np.ndarray
    cad_categories: np.ndarray
    cad_mesh_paths: list[Path]
    cad_occupancy: np.ndarray
    cad_scale: np.ndarray
    queries: ScanCrops
    ground_truth: list[list[int]]
    cad_metric_extents: np.ndarray | None = None  # (C, 3) real sizes in metres, NaN where unknown

    @property
    def query_sizes(self) -> np.ndarray:
        """(Q,) the diagonal of each query's box in metres (what the re-rank's size term reads)."""
        return np.linalg.norm(np.asarray(self.queries.box_extents, np.float64), axis=1)

    @property
    def num_queries(self) -> int:
        return len(self.queries)

    @property
    def num_cads(self) -> int:
        return len(self.cad_ids)

    @property
    def query_occupancy(self) -> np.ndarray:
        return self.queries.occupancy

    @property
    def query_scale(self) -> np.ndarray:
        return self.queries.scale

    @property
    def query_categories(self) -> np.ndarray:
        return self.queries.category

    @property
    def train_crop_file(self) -> Path:
        return crop_path(self.scans_dir, "train")

    def load_split(self, split: str) -> ScanCrops:
        """Returns the crops of another split (train/val) of the same scans, e.g. for training."""
        return read_crops(crop_path(self.scans_dir, split))


def read_scan_splits(scans_dir: Path) -> Splits:
    """Returns ``<scans>/splits.json``; ValueError when it is missing or malformed."""
    path = splits_path(scans_dir)
    if not path.is_file():
        raise ValueError(f"`--scans` {scans_dir}: splits.json missing")
    return read_splits(path)


def read_ground_truth(scans_dir: Path, keys: np.ndarray | list[str]) -> dict[str, list[str]]:
    """Returns {object key: ranked 1-3 CAD ids} for the given object keys.

    This is the only reader of scan-CAD associations in the evaluation package. Raises
    ``ValueError`` when the file is missing or a key has no ground truth.
    """
    from readers.ground_truth import ground_truth_path
    from readers.ground_truth import read_ground_truth as read_entries

    path = ground_truth_path(scans_dir)
    if not path.is_file():
        raise ValueError(f"`--scans` {scans_dir}: evaluation.json (the ground truth) missing")
    table = read_entries(path)
    out: dict[str, list[str]] = {}
    missing = []
    for key in keys:
        key = str(key)
        if key not in table:
            missing.append(key)
            continue
        ids = table[key].cad_ids[:3]
        if not ids:
            raise ValueError(f"{path}: object {key!r} has an empty ground-truth list")
        out[key] = ids
    if missing:
        raise ValueError(f"{path}: {len(missing)} test objects have no ground truth, e.g. {missing[:3]}")
    return out


@dataclass
class CheckedInputs:
    """What :func:`check_inputs` found: enough to load the benchmark without re-validating."""

    protocol: str
    boxes: str
    resolution: int
    scans_dir: Path
    cads_dir: Path
    catalog: list
    query_file: Path
    gt_ids: dict[str, list[str]]
    query_keys: np.ndarray


def check_inputs(
    cads_dir: Path, scans_dir: Path, protocol: str | None = None, boxes: str | None = None
) -> CheckedInputs:
    """Validates the scans folder and the CAD folder against each other; no heavy work.

    Raises ``ValueError`` naming the problem: missing folders or files, a protocol that does
    not match ``splits.json``, a box kind that does not match ``manifest.json``, or
    ground-truth CADs absent from the CAD folder.
    """
    from readers.shapenet import read_catalog

    cads_dir, scans_dir = Path(cads_dir), Path(scans_dir)
    if not scans_dir.is_dir():
        raise ValueError(f"`--scans` {scans_dir} is not a folder")
    if not cads_dir.is_dir():
        raise ValueError(f"`--cads` {cads_dir} is not a folder")
    splits = read_scan_splits(scans_dir)
    if protocol is not None and protocol != splits.protocol:
        raise ValueError(
            f"`--protocol` {protocol} does not match {scans_dir / 'splits.json'} "
            f"(protocol {splits.protocol!r})"
        )
    kind = box_kind(scans_dir)  # a predicted-box benchmark is its own scans folder
    if boxes is not None and boxes != kind:
        raise ValueError(
            f"`--boxes` {boxes} does not match {scans_dir / 'manifest.json'} (boxes {kind!r}); "
            f"predicted-box crops come from `cadret synth scans --boxes predicted`"
        )
    boxes = kind
    qfile = crop_path(scans_dir, "test")
    if not qfile.is_file():
        raise ValueError(f"crop file missing: {qfile}")
    resolution, keys = read_crop_keys(qfile)
    if len(keys) == 0:
        raise ValueError(f"{qfile}: the test split holds no objects")
    gt = read_ground_truth(scans_dir, keys)
    catalog = read_catalog(cads_dir)
    known = {e.cad_id for e in catalog}
    absent = sorted({c for ids in gt.values() for c in ids} - known)
    if absent:
        raise ValueError(
            f"`--cads` {cads_dir} misses {len(absent)} annotated ground-truth CAD models "
            f"(e.g. {absent[:3]}); evaluate against the CAD folder the scans were made from"
        )
    return CheckedInputs(
        protocol=splits.protocol, boxes=boxes, resolution=resolution, scans_dir=scans_dir,
        cads_dir=cads_dir, catalog=catalog, query_file=qfile, gt_ids=gt, query_keys=keys,
    )


def load_benchmark(
    checked: CheckedInputs, voxel_cache: Path | None = None, progress: bool = False
) -> Benchmark:
    """Returns the benchmark: test queries, ground truth as CAD rows, voxelised database.

    ``voxel_cache``: the CAD voxel cache folder (None: ``model.data``'s default, shared with
    `cadret train` and the index).
    """
    from model.data import load_cad_database

    catalog = checked.catalog
    cad_ids = np.array([e.cad_id for e in catalog])
    row = {c: i for i, c in enumerate(cad_ids)}
    # the training pipeline's own loader: the very voxels the models were trained against
    db = load_cad_database(checked.cads_dir, voxel_cache, resolution=checked.resolution, progress=progress)
    if list(db.ids) != list(cad_ids):
        raise ValueError(f"`--cads` {checked.cads_dir}: the catalog changed while loading")
    occ, scale = db.occupancy, db.scale
    queries = read_crops(checked.query_file)
    gt = [[row[c] for c in checked.gt_ids[str(k)]] for k in queries.object_key]
    return Benchmark(
        protocol=checked.protocol,
        boxes=checked.boxes,
        resolution=checked.resolution,
        scans_dir=checked.scans_dir,
        cads_dir=checked.cads_dir,
        cad_ids=cad_ids,
        cad_categories=np.array([e.synset for e in catalog]),
        cad_mesh_paths=[Path(e.mesh_path) for e in catalog],
        cad_occupancy=occ,
        cad_scale=scale,
        queries=queries,
        ground_truth=gt,
        cad_metric_extents=read_metric_extents_of(catalog),
    )


def subset_queries(benchmark: Benchmark, count: int, seed: int = 0) -> Benchmark:
    """Returns the benchmark restricted to a seeded random subset of ``count`` test queries."""
    from dataclasses import replace

    if count >= benchmark.num_queries:
        return benchmark
    rows = np.sort(np.random.default_rng(seed).choice(benchmark.num_queries, size=count, replace=False))
    return replace(benchmark, queries=benchmark.queries.subset(rows), ground_truth=[benchmark.ground_truth[i] for i in rows])


def split_benchmark(benchmark: Benchmark, split: str) -> Benchmark:
    """Returns the benchmark with the crops and ground truth of another split (``val``: to
    select and calibrate on; the test split stays for the one reading of a shipped model)."""
    from dataclasses import replace

    queries = benchmark.load_split(split)
    row = {c: i for i, c in enumerate(benchmark.cad_ids)}
    gt_ids = read_ground_truth(benchmark.scans_dir, queries.object_key)
    return replace(benchmark, queries=queries,
                   ground_truth=[[row[c] for c in gt_ids[str(k)]] for k in queries.object_key])
