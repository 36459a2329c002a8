"""`cadret index build --engine ray`: the voxel and embedding caches filled on a Ray cluster.

The catalog is a Ray dataset of (mesh path, voxel key) rows; ``map_batches`` voxelises them on
the cluster's CPUs (``voxelize_batch``) and then embeds them: on CPUs in the same tasks
(``embed_batch``: Ray fuses the two steps, so every CPU voxelises and embeds), on CUDA in an
actor per GPU (``_Embed``, half precision). The driver writes what comes back into its caches, the very files a local
build writes (``readers.voxel_cache.VoxelCache``, ``index.embeddings.EmbeddingCache``: keyed by
content), and ``index.build.load_or_build`` then builds, validates and persists the index from
them as a local build does. So a Ray build equals a local build bit for bit
(tests/index/test_ray_build.py). Ray schedules; this module holds no pool or queue of its own.

On a cluster every node must read the catalog's meshes at the driver's paths (a shared
volume) and the checkpoint folder likewise; the caches and the index stay on the driver.
Optional: ``pip install 'cadret[distributed]'`` (``ray[data]``).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class RayFill:
    """What a Ray pass put into the caches."""

    voxelized: int = 0
    embedded: int = 0
    skipped: list[dict] = field(default_factory=list)  # [{"path", "error"}]
    seconds: float = 0.0


def voxelize_batch(batch: dict, spec) -> dict:
    """Ray ``map_batches`` function: mesh paths -> bit-packed voxels, scale and box (CPU)."""
    from geometry import MeshLoadError
    from readers.voxel_cache import voxelize_cad

    n, cells = len(batch["key"]), spec.resolution ** 3
    occ = np.zeros((n, (cells + 7) // 8), dtype=np.uint8)
    scale = np.zeros((n, 3), dtype=np.float32)
    center = np.zeros((n, 3), dtype=np.float64)
    extents = np.zeros((n, 3), dtype=np.float64)
    errors = [""] * n
    for i, path in enumerate(batch["mesh_path"]):
        try:
            vox = voxelize_cad(str(path), spec)
        except (MeshLoadError, ValueError) as exc:
            errors[i] = str(exc) or type(exc).__name__
            continue
        occ[i] = np.packbits(vox.occupancy.reshape(-1))
        scale[i], center[i], extents[i] = vox.scale, vox.center, vox.extents
    return {"key": batch["key"], "mesh_path": batch["mesh_path"], "occupancy": occ, "scale": scale,
            "center": center, "extents": extents, "error": np.array(errors, dtype=object)}


@functools.lru_cache(maxsize=2)
def _encoder(checkpoint: str, device: str):
    """Returns (what embeds on ``device``, embedding size): loaded once per Ray worker process."""
    from index.build import embedding_encoder
    from model.checkpoint import load_checkpoint

    loaded = load_checkpoint(checkpoint)
    loaded.encoder.eval()
    return embedding_encoder(loaded.encoder, device), int(loaded.encoder.config.embed_dim)


def embed_batch(batch: dict, checkpoint: str, device: str, resolution: int, batch_size: int) -> dict:
    """Ray ``map_batches`` function: voxelised rows -> plus their ``embedding`` (zeros where the
    mesh failed), padded to ``batch`` rows as a local build embeds (``index.build.embed_grids``)."""
    from index.build import embed_grids

    encoder, dim = _encoder(checkpoint, device)
    r = resolution
    ok = np.array([not e for e in batch["error"]], dtype=bool)
    emb = np.zeros((len(ok), dim), dtype=np.float32)
    if ok.any():
        occ = np.unpackbits(batch["occupancy"][ok], axis=1, count=r ** 3).astype(bool).reshape(-1, r, r, r)
        emb[ok] = embed_grids(encoder, occ, batch["scale"][ok].astype(np.float32), batch_size, device)
    return {**batch, "embedding": emb}


class _Embed:
    """Ray ``map_batches`` class for GPUs: an actor holds the encoder on its GPU."""

    def __init__(self, checkpoint: str, device: str, resolution: int, batch_size: int) -> None:
        self.kwargs = {"checkpoint": checkpoint, "device": device, "resolution": resolution,
                       "batch_size": batch_size}
        _encoder(checkpoint, device)

    def __call__(self, batch: dict) -> dict:
        return embed_batch(batch, **self.kwargs)


def fill_caches_with_ray(
    cad_root: Path | str,
    checkpoint: Path | str,
    cache_dir: Path | str,
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    batch: int = 64,
    voxel_batch: int = 16,
    device: str = "cpu",
) -> RayFill:
    """Voxelises and embeds on Ray every CAD of ``cad_root`` missing from the caches, and writes
    the results into ``cache_dir``'s voxel and embedding caches (what ``load_or_build`` reads).

    ``address``: a running cluster (``ray start --head`` prints it); None: a local instance with
    ``num_cpus`` CPUs (None: all). ``device`` "cpu", "cuda" (an embedding actor per GPU, half
    precision) or "auto" (cuda when the cluster has GPUs).
    """
    import ray

    from geometry import GridSpec
    from index.build import embedding_cache, scan_catalog
    from model.checkpoint import load_checkpoint
    from readers.voxel_cache import CadVoxels, VoxelCache, file_hasher, voxel_key

    start = time.perf_counter()
    cache_dir = Path(cache_dir)
    loaded = load_checkpoint(checkpoint)
    r = int(loaded.encoder.config.resolution)
    spec = GridSpec(resolution=r)
    catalog = scan_catalog(cad_root, file_hasher(cache_dir / "voxels"), spec)
    fill = RayFill()
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, num_cpus=None if address else num_cpus, include_dashboard=False,
                 log_to_driver=False, configure_logging=False)
    try:
        gpus = int(ray.cluster_resources().get("GPU", 0))
        if device == "auto":
            device = "cuda" if gpus else "cpu"
        if device == "cuda" and not gpus:
            raise ValueError("`device` is cuda but the Ray cluster has no GPU")
        voxels = VoxelCache(cache_dir / "voxels")
        embeddings = embedding_cache(cache_dir, loaded.content_hash, device)
        todo = []
        for entry, mesh_hash in zip(catalog.entries, catalog.mesh_hashes, strict=True):
            key = voxel_key(mesh_hash, spec)
            if not (voxels.path(key).is_file() and embeddings.path(key).is_file()):
                todo.append({"mesh_path": str(entry.mesh_path), "key": key})
        if todo:
            ds = ray.data.from_items(todo)
            ds = ds.map_batches(voxelize_batch, fn_kwargs={"spec": spec}, batch_size=voxel_batch,
                                batch_format="numpy")
            embed_kwargs = {"checkpoint": str(checkpoint), "device": device, "resolution": r, "batch_size": batch}
            if device == "cuda":
                ds = ds.map_batches(_Embed, fn_constructor_kwargs=embed_kwargs, batch_size=batch,
                                    batch_format="numpy", concurrency=gpus, num_gpus=1)
            else:
                ds = ds.map_batches(embed_batch, fn_kwargs=embed_kwargs, batch_size=batch,
                                    batch_format="numpy")
            for batch in ds.iter_batches(batch_size=None, batch_format="numpy"):
                for i, key in enumerate(batch["key"]):
                    if batch["error"][i]:
                        fill.skipped.append({"path": str(batch["mesh_path"][i]), "error": str(batch["error"][i])})
                        continue
                    if not voxels.path(key).is_file():
                        occ = np.unpackbits(batch["occupancy"][i], count=r ** 3).astype(bool).reshape(r, r, r)
                        voxels.put(key, CadVoxels(occ, batch["scale"][i], batch["center"][i], batch["extents"][i]))
                        fill.voxelized += 1
                    embeddings.put(key, batch["embedding"][i])
                    fill.embedded += 1
    finally:
        if started:
            ray.shutdown()
    fill.seconds = time.perf_counter() - start
    return fill
