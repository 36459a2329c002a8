"""Building the index: catalog -> voxels (cached) -> embeddings (cached) -> FAISS -> store.

``load_or_build`` is what a service start does: hash the catalog (content hashes memoised by
stat, so an unchanged database reads no mesh), load the persisted index when its manifest
matches the catalog and checkpoint hashes and every checksum holds; otherwise (missing,
stale, damaged) build a new one from the caches and persist it. A warm start therefore
re-embeds nothing, and a damaged index is rebuilt, never loaded.

The voxelisation runs on every core (``cadret.pool.worker_pool``: forked workers, each reading
or writing the voxel cache); the encoder runs in the calling process, on the CPU or, with
``device="cuda"``, on the GPU in half precision (``resolve_device``).
"""

from __future__ import annotations

import hashlib
import logging
import os
import stat
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from index.embeddings import EmbeddingCache
from index.faiss_index import CadIndex, CadRecord, resolve_index_type
from index.store import IndexCorruptError, IndexMismatchError, IndexStore, StoredIndex
from readers.voxel_cache import (
    CadVoxels,
    FileHasher,
    VoxelCache,
    file_hasher,
    voxel_key,
    voxelize_cad,
)

if TYPE_CHECKING:  # model.checkpoint imports torch; the annotation alone needs no import
    from model.checkpoint import LoadedCheckpoint

log = logging.getLogger("cadret.index")

# (stage, done, total): stages "catalog", "voxelize", "embed", "index", "validate", "persist"
ProgressFn = Callable[[str, int, int], None]


class IndexValidationError(Exception):
    """A freshly built index failed validation (count, or a probed CAD not retrieving itself)."""


def _noop(stage: str, done: int, total: int) -> None:
    return None


DEVICES: tuple[str, ...] = ("auto", "cpu", "cuda")


def resolve_device(device: str) -> str:
    """Returns "cpu" or "cuda" for a ``CADRET_DEVICE`` value ("auto": CUDA when torch sees a
    GPU); ValueError naming ``device`` when it is unknown or CUDA is asked for and absent."""
    import torch

    if device not in DEVICES:
        raise ValueError(f"`device` must be one of {DEVICES}, got {device!r}")
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("`device` is cuda but torch sees no CUDA device (CADRET_DEVICE=cpu or auto)")
    return device


def embedding_encoder(encoder, device: str):
    """Returns what embeds on ``device`` ("cpu"/"cuda"): on the CPU the float32 ``encoder``
    itself; on CUDA a frozen half-precision copy on the GPU (``model.encoder.FrozenEncoder``)."""
    if device != "cuda":
        return encoder
    import copy

    from model.encoder import FrozenEncoder

    return FrozenEncoder(copy.deepcopy(encoder).to("cuda").eval(), half=True)


def embed_grids(encoder, occupancy: np.ndarray, scale: np.ndarray, batch: int, device: str = "cpu") -> np.ndarray:
    """Returns the (N, E) embeddings of CAD grids (N, R, R, R) with scales (N, 3), ``batch`` at a
    time, each call padded to exactly ``batch`` rows: the CPU kernels differ in the last bits
    between batch sizes (not between rows or their neighbours), so a CAD's embedding does not
    depend on which CADs happened to be embedded with it (a local build, a partial rebuild
    and a Ray build give the same bits)."""
    from model.encoder import embed_numpy

    n, r = occupancy.shape[0], occupancy.shape[1]
    out = np.empty((n, int(encoder.config.embed_dim)), dtype=np.float32)
    occ_pad = np.zeros((batch, r, r, r), dtype=bool)
    scale_pad = np.full((batch, scale.shape[1]), 1.0 / np.sqrt(scale.shape[1]), dtype=np.float32)
    for start in range(0, n, batch):
        m = min(batch, n - start)
        occ_pad[:m], scale_pad[:m] = occupancy[start:start + m], scale[start:start + m]
        out[start:start + m] = embed_numpy(encoder, occ_pad, scale_pad, batch_size=batch, device=device)[:m]
    return out


def default_workers() -> int:
    """Returns the voxelisation processes of a build: one per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class CatalogSnapshot:
    """A CAD folder's entries with the content hash of every mesh and of the whole catalog."""

    root: Path
    entries: list  # list[readers.shapenet.CadEntry], sorted by cad_id
    mesh_hashes: list[str]
    catalog_hash: str
    refused: list[dict] = field(default_factory=list)  # [{"path", "error"}]: meshes that leave the root


class _InsideRoot:
    """``(path) -> bool``: whether a path under a root resolves inside it. Resolves only where a
    component below the root is a symbolic link (one ``lstat`` per component, folders memoised),
    instead of a full ``realpath`` per file: a 51,300-model catalog is checked at every start."""

    def __init__(self, root: Path) -> None:
        self.root = str(root)
        self.real_root = os.path.realpath(root)
        self._plain: set[str] = set()  # folders below the root that are no links

    def __call__(self, path: Path | str) -> bool:
        text = str(path)
        prefix = self.root.rstrip(os.sep) + os.sep
        if not text.startswith(prefix):
            return self._resolved(text)
        parts = text[len(prefix):].split(os.sep)
        current = prefix.rstrip(os.sep)
        for i, part in enumerate(parts):
            if part in ("", ".", ".."):
                return self._resolved(text)
            current = current + os.sep + part
            if current in self._plain:
                continue
            try:
                is_link = stat.S_ISLNK(os.lstat(current).st_mode)
            except OSError:
                return self._resolved(text)
            if is_link:
                return self._resolved(text)
            if i < len(parts) - 1:
                self._plain.add(current)
        return True

    def _resolved(self, text: str) -> bool:
        return os.path.commonpath([self.real_root, os.path.realpath(text)]) == self.real_root


def scan_catalog(root: Path | str, hasher: FileHasher | None = None, spec=None) -> CatalogSnapshot:
    """Returns the catalog of ``root`` with content hashes (ValueError when it holds no CAD)."""
    from geometry import GridSpec
    from readers.shapenet import read_catalog

    spec = spec or GridSpec()
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"`cad_root` {str(root)!r} is not a folder")
    hasher = hasher or FileHasher()
    entries, refused = [], []
    inside = _InsideRoot(root)
    for e in read_catalog(root):
        # a link out of the catalog (a mesh, or a whole models/ folder) would be served to anyone
        if not inside(e.mesh_path):
            refused.append({"path": _relative(e.mesh_path, root), "error": "links outside the CAD folder"})
        else:
            entries.append(e)
    if not entries:
        raise ValueError(f"`cad_root` {str(root)!r} holds no CAD model (ShapeNet v1/v2 layout)")
    hashes = [hasher.hash(e.mesh_path) for e in entries]
    hasher.save()
    # v2: indexes of v1 predate the CADs' real sizes in the id map, and are rebuilt once
    h = hashlib.sha256(f"cadret-catalog-v2 r{spec.resolution} p{spec.padding}\n".encode())
    for e, mh in zip(entries, hashes, strict=True):
        h.update(f"{e.cad_id}\t{e.category}\t{mh}\n".encode())
    return CatalogSnapshot(root=root, entries=entries, mesh_hashes=hashes, catalog_hash=h.hexdigest(),
                           refused=refused)


@dataclass
class BuildResult:
    """A built (not yet persisted) index and what it cost."""

    index: CadIndex
    catalog: CatalogSnapshot
    voxel_keys: list[str]  # per index row
    skipped: list[dict] = field(default_factory=list)  # [{"path", "error"}]
    voxelized: int = 0  # voxel cache misses
    embedded: int = 0  # embedding cache misses (objects through the encoder)
    seconds: float = 0.0


def _relative(path: Path, root: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(root.resolve()))
    except ValueError:
        return str(path)


class _PendingEmbeddings:
    """The gathered CADs whose embedding is not cached yet, embedded ``batch`` at a time into
    the cache and into their row of ``vectors``."""

    def __init__(self, encoder, cache: EmbeddingCache, batch: int, keys: list[str],
                 vectors: list[np.ndarray | None], device: str = "cpu") -> None:
        self.encoder, self.cache, self.batch, self.device = encoder, cache, batch, device
        self.keys, self.vectors = keys, vectors
        self.waiting: list[tuple[int, CadVoxels]] = []  # (row, voxels)
        self.embedded = 0  # objects through the encoder

    def add(self, row: int, voxels: CadVoxels) -> bool:
        """Queues ``row``; returns True when that filled a batch and embedded it."""
        self.waiting.append((row, voxels))
        if len(self.waiting) < self.batch:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Embeds every queued row."""
        if not self.waiting:
            return
        occ = np.stack([v.occupancy for _, v in self.waiting])  # (B, R, R, R)
        scale = np.stack([v.scale for _, v in self.waiting]).astype(np.float32)  # (B, 3)
        emb = embed_grids(self.encoder, occ, scale, self.batch, self.device)  # (B, E)
        for (row, _), vec in zip(self.waiting, emb, strict=True):
            self.cache.put(self.keys[row], vec)
            self.vectors[row] = vec
        self.embedded += len(self.waiting)
        self.waiting.clear()


def _cad_record(entry, voxels: CadVoxels, root: Path) -> CadRecord:
    """Returns the index record of a catalog entry (mesh path relative to the catalog root),
    with the CAD's real size when its catalog gives one."""
    from readers.shapenet import read_metric_extents

    return CadRecord(
        cad_id=entry.cad_id,
        synset=entry.synset,
        model_id=entry.model_id,
        category=entry.category,
        mesh_path=_relative(entry.mesh_path, root),
        center=tuple(float(v) for v in voxels.center),  # type: ignore[arg-type]
        extents=tuple(float(v) for v in voxels.extents),  # type: ignore[arg-type]
        metric_extents=read_metric_extents(entry.mesh_path),
    )


@dataclass
class _Rows:
    """The index rows gathered from a catalog: one record, voxel key and embedding per CAD."""

    records: list[CadRecord] = field(default_factory=list)
    keys: list[str] = field(default_factory=list)
    vectors: list[np.ndarray | None] = field(default_factory=list)  # None until embedded
    grids: list[np.ndarray] = field(default_factory=list)  # bit-packed CAD grids (re-ranking)
    skipped: list[dict] = field(default_factory=list)  # [{"path", "error"}]
    voxelized: int = 0
    embedded: int = 0


def cached_voxels(task: tuple[str, str, str, object]) -> tuple[CadVoxels | None, bool, str | None]:
    """(mesh path, voxel key, voxel cache root, GridSpec) -> (voxels, computed now, error):
    the cached voxels of one CAD, or voxelised and cached; (None, False, message) when the mesh
    cannot be voxelised. A top-level function: the build's worker processes run it."""
    from geometry import MeshLoadError

    mesh_path, key, root, spec = task
    cache = VoxelCache(root)
    vox = cache.get(key)
    if vox is not None:
        return vox, False, None
    try:
        vox = voxelize_cad(mesh_path, spec)
    except (MeshLoadError, ValueError) as exc:
        return None, False, str(exc)
    cache.put(key, vox)
    return vox, True, None


def _voxels_in_order(tasks: list, workers: int):
    """Yields ``cached_voxels`` of each task in order, on ``workers`` processes (1: here)."""
    if workers <= 1 or len(tasks) < 2:
        yield from map(cached_voxels, tasks)
        return
    from cadret.pool import worker_pool

    # trimesh (load_mesh's lazy import) may be mid-import in a request thread of the server
    with worker_pool(min(workers, len(tasks)), preload=("trimesh",)) as pool:
        # ordered and lazy: rows stay in catalog order, and only a few grids wait in memory
        yield from pool.imap(cached_voxels, tasks, chunksize=8)


def _gather_rows(
    catalog: CatalogSnapshot,
    encoder,
    voxels: VoxelCache,
    embeddings: EmbeddingCache,
    spec,
    embed_batch: int,
    progress: ProgressFn,
    *,
    workers: int = 1,
    device: str = "cpu",
) -> _Rows:
    """Returns every loadable CAD's row: voxels and embedding from the caches, or computed and
    cached; the voxels come from ``workers`` processes, and the CADs still to embed go through
    the encoder ``embed_batch`` at a time while the catalog is walked."""
    from geometry.overlap import pack_grids, surface_shell

    rows = _Rows(skipped=list(catalog.refused))
    pending = _PendingEmbeddings(encoder, embeddings, embed_batch, rows.keys, rows.vectors, device)
    dim = int(encoder.config.embed_dim)
    n = len(catalog.entries)
    keys = [voxel_key(h, spec) for h in catalog.mesh_hashes]
    tasks = [(str(e.mesh_path), k, str(voxels.root), spec) for e, k in zip(catalog.entries, keys, strict=True)]
    for i, (entry, key, (vox, computed, error)) in enumerate(
        zip(catalog.entries, keys, _voxels_in_order(tasks, workers), strict=True)
    ):
        vec = embeddings.get(key, dim)
        if vox is None:
            rows.skipped.append({"path": _relative(entry.mesh_path, catalog.root), "error": error})
            log.warning("skipping %s: %s", entry.cad_id, error)
            progress("voxelize", i + 1, n)
            continue
        rows.voxelized += int(computed)
        rows.records.append(_cad_record(entry, vox, catalog.root))
        rows.keys.append(key)
        rows.vectors.append(vec)
        rows.grids.append(pack_grids(surface_shell(vox.occupancy)[None])[0])
        if vec is None and pending.add(len(rows.records) - 1, vox):
            progress("embed", i + 1, n)
        progress("voxelize", i + 1, n)
    pending.flush()
    progress("embed", n, n)
    rows.embedded = pending.embedded
    return rows


def build_index(
    catalog: CatalogSnapshot,
    encoder,
    checkpoint_hash: str,
    cache_dir: Path | str,
    *,
    index_type: str = "flat",
    spec=None,
    embed_batch: int = 64,
    progress: ProgressFn | None = None,
    workers: int | None = None,
    device: str = "cpu",
) -> BuildResult:
    """Returns a new index over ``catalog`` embedded by ``encoder`` (model.encoder.Encoder).

    ``workers`` voxelising processes (None: one per core); ``device`` "cpu" or "cuda" (the
    encoder as ``embedding_encoder`` gives it, and the FAISS GPU copy). Meshes that cannot be
    loaded are skipped and listed in ``BuildResult.skipped``. Raises ValueError when no CAD at
    all could be voxelised.
    """
    from geometry import GridSpec

    start = time.perf_counter()
    spec = spec or GridSpec(resolution=int(encoder.config.resolution))
    progress = progress or _noop
    cache_dir = Path(cache_dir)
    rows = _gather_rows(
        catalog,
        embedding_encoder(encoder, device),
        VoxelCache(cache_dir / "voxels"),
        embedding_cache(cache_dir, checkpoint_hash, device),
        spec,
        embed_batch,
        progress,
        workers=default_workers() if workers is None else workers,
        device=device,
    )
    if not rows.records:
        raise ValueError(f"no CAD of {catalog.root} could be voxelised ({len(rows.skipped)} skipped)")
    progress("index", 0, 1)
    index = CadIndex(np.stack(rows.vectors).astype(np.float32), rows.records, index_type,  # (N, E)
                     grids=np.stack(rows.grids), device=device)
    progress("index", 1, 1)
    return BuildResult(
        index=index,
        catalog=catalog,
        voxel_keys=rows.keys,
        skipped=rows.skipped,
        voxelized=rows.voxelized,
        embedded=rows.embedded,
        seconds=time.perf_counter() - start,
    )


def embedding_cache(cache_dir: Path | str, checkpoint_hash: str, device: str = "cpu") -> EmbeddingCache:
    """Returns the embedding cache of a checkpoint for ``device``'s precision (CUDA: float16)."""
    return EmbeddingCache(Path(cache_dir) / "embeddings", checkpoint_hash,
                          precision="fp16" if device == "cuda" else "fp32")


def probe_rows(count: int, probes: int) -> np.ndarray:
    """Returns up to ``probes`` rows spread evenly over ``count`` rows (deterministic)."""
    if count <= probes:
        return np.arange(count, dtype=np.int64)
    return np.unique(np.linspace(0, count - 1, probes).round().astype(np.int64))


def validate_index(
    result: BuildResult,
    encoder,
    cache_dir: Path | str,
    *,
    expected_count: int | None = None,
    probes: int = 64,
    tie_tolerance: float = 1e-4,
    progress: ProgressFn | None = None,
    device: str = "cpu",
) -> None:
    """Checks a built index: the count, and that every probed CAD retrieves itself first.

    Each probe's cached voxels go through the encoder again and are searched; the probe's own
    row must come first, or tie with the first within ``tie_tolerance`` (two CADs whose
    grids and scales are identical embed identically). Raises IndexValidationError.
    """
    progress = progress or _noop
    index = result.index
    if expected_count is not None and index.size != expected_count:
        raise IndexValidationError(f"index holds {index.size} CADs, expected {expected_count}")
    if index.size == 0:
        raise IndexValidationError("index is empty")
    voxels = VoxelCache(Path(cache_dir) / "voxels")
    rows = probe_rows(index.size, probes)
    grids = []
    for row in rows:
        vox = voxels.get(result.voxel_keys[int(row)])
        if vox is None:
            raise IndexValidationError(f"voxels of {index.records[int(row)].cad_id} vanished from the cache")
        grids.append(vox)
    occ = np.stack([g.occupancy for g in grids])
    scale = np.stack([g.scale for g in grids]).astype(np.float32)
    emb = embed_grids(embedding_encoder(encoder, device), occ, scale, probes, device)  # (P, E)
    scores, found = index.search(emb, 1)
    own = np.einsum("pe,pe->p", emb / np.linalg.norm(emb, axis=1, keepdims=True), index.embeddings[rows])
    for p, row in enumerate(rows):
        if found[p, 0] != row and own[p] < scores[p, 0] - tie_tolerance:
            cad = index.records[int(row)].cad_id
            other = index.records[int(found[p, 0])].cad_id if found[p, 0] >= 0 else "nothing"
            raise IndexValidationError(
                f"probe {cad} retrieves {other} first (score {scores[p, 0]:.4f} > own {own[p]:.4f})"
            )
        progress("validate", p + 1, len(rows))


def _store(cache_dir: Path | str, store_dir: Path | str | None) -> IndexStore:
    """Returns the index store: ``store_dir``, else the cache's ``index/``."""
    return IndexStore(Path(store_dir) if store_dir is not None else Path(cache_dir) / "index")


def load_stored(
    cad_root: Path | str,
    loaded_checkpoint: LoadedCheckpoint,
    cache_dir: Path | str,
    *,
    store_dir: Path | str | None = None,
    index_type: str = "flat",
    device: str = "cpu",
) -> StoredIndex | None:
    """Returns the store's `CURRENT` version when it was built from the folder ``cad_root`` with
    this checkpoint and index type (``"auto"``: the type its size resolves to), without reading
    the catalog; None otherwise (nothing built, another folder or checkpoint, damaged).

    Whether the folder's content still matches is ``catalog_changes``' question: a service
    answers from this version at once and asks it in the background (``CADRET_CATALOG_CHECK``).
    """
    store = _store(cache_dir, store_dir)
    try:
        stored = store.load(
            expected_checkpoint_hash=loaded_checkpoint.content_hash,
            expected_catalog_root=str(Path(cad_root).resolve()),
            expected_index_type=None if index_type == "auto" else index_type,
            device=resolve_device(device),
        )
    except FileNotFoundError:
        return None
    except (IndexMismatchError, IndexCorruptError) as exc:
        log.info("the stored index does not serve this folder as it is (%s): checking the catalog", exc)
        return None
    if stored.manifest.index_type != resolve_index_type(index_type, stored.manifest.count):
        return None
    log.info("loaded index %s (%d CADs) from %s; its catalog is checked next", stored.manifest.version,
             stored.index.size, stored.path)
    return stored


def catalog_changes(manifest, cad_root: Path | str, cache_dir: Path | str,
                    index_type: str = "flat") -> str | None:
    """Returns what differs between a stored version (its ``Manifest``) and the catalog folder as
    it is now (content hash, or the index type its size resolves to); None when it is current."""
    from geometry import GridSpec

    catalog = scan_catalog(cad_root, file_hasher(Path(cache_dir) / "voxels"),
                           GridSpec(resolution=manifest.resolution, padding=manifest.padding))
    if catalog.catalog_hash != manifest.catalog_hash:
        return f"the catalog's content changed ({len(catalog.entries)} CADs now, {manifest.count} indexed)"
    wanted = resolve_index_type(index_type, len(catalog.entries))
    if wanted != manifest.index_type:
        return f"{len(catalog.entries)} CADs resolve to a {wanted} index, the stored one is {manifest.index_type}"
    return None


def load_or_build(
    cad_root: Path | str,
    loaded_checkpoint: LoadedCheckpoint,
    cache_dir: Path | str,
    *,
    store_dir: Path | str | None = None,
    index_type: str = "flat",
    embed_batch: int = 64,
    validate_probes: int = 64,
    progress: ProgressFn | None = None,
    make_current: bool = True,
    checkpoint_path: Path | str | None = None,
    workers: int | None = None,
    device: str = "cpu",
) -> tuple[StoredIndex, BuildResult | None]:
    """Returns the index for (catalog, checkpoint): loaded when the store matches, else built.

    The second value is the build result when a build happened (None on a warm load). With
    ``make_current=False`` a new build is persisted without moving the store's `CURRENT` (the
    caller does it after swapping it in). ``checkpoint_path`` (the folder ``loaded_checkpoint`` came from) is
    recorded in the manifest of a new build. ``index_type`` "auto" is resolved by the catalog's
    size (``index.faiss_index.resolve_index_type``); ``device`` "auto", "cpu" or "cuda"
    (``resolve_device``); ``workers`` as ``build_index``'s.
    """
    from geometry import GridSpec

    cache_dir = Path(cache_dir)
    store = _store(cache_dir, store_dir)
    encoder = loaded_checkpoint.encoder
    spec = GridSpec(resolution=int(encoder.config.resolution))
    progress = progress or _noop
    progress("catalog", 0, 1)
    catalog = scan_catalog(cad_root, file_hasher(cache_dir / "voxels"), spec)
    progress("catalog", 1, 1)
    index_type = resolve_index_type(index_type, len(catalog.entries))
    device = resolve_device(device)
    try:
        stored = store.load(
            expected_checkpoint_hash=loaded_checkpoint.content_hash,
            expected_catalog_hash=catalog.catalog_hash,
            expected_index_type=index_type,
            device=device,
        )
        log.info("loaded index %s (%d CADs) from %s", stored.manifest.version, stored.index.size, stored.path)
        return stored, None
    except FileNotFoundError:
        log.info("no persisted index in %s: building", store.root)
    except IndexMismatchError as exc:
        log.info("persisted index is stale (%s): rebuilding", exc)
    except IndexCorruptError as exc:
        log.warning("persisted index is damaged (%s): rebuilding, not loading it", exc)

    result = build_index(
        catalog,
        encoder,
        loaded_checkpoint.content_hash,
        cache_dir,
        index_type=index_type,
        spec=spec,
        embed_batch=embed_batch,
        progress=progress,
        workers=workers,
        device=device,
    )
    validate_index(
        result,
        encoder,
        cache_dir,
        expected_count=len(catalog.entries) + len(catalog.refused) - len(result.skipped),
        probes=validate_probes,
        progress=progress,
        device=device,
    )
    progress("persist", 0, 1)
    stored = store.save(
        result.index,
        checkpoint_hash=loaded_checkpoint.content_hash,
        checkpoint_trained=loaded_checkpoint.trained,
        catalog_hash=catalog.catalog_hash,
        catalog_root=str(Path(cad_root).resolve()),
        resolution=spec.resolution,
        padding=spec.padding,
        build_seconds=result.seconds,
        skipped=result.skipped,
        make_current=make_current,
        checkpoint_path=str(Path(checkpoint_path).resolve()) if checkpoint_path is not None else "",
    )
    progress("persist", 1, 1)
    log.info(
        "built index %s: %d CADs (%d voxelised, %d embedded, %d skipped) in %.1f s",
        stored.manifest.version,
        result.index.size,
        result.voxelized,
        result.embedded,
        len(result.skipped),
        result.seconds,
    )
    return stored, result
