"""Building and loading the index a process serves: a ``ServingIndex`` from the store.

``build_serving_index`` is what startup and a rebuild job do (load the store's version when it
matches the CAD folder and checkpoint, else build, validate and persist a new one);
``load_serving_version`` is how a process follows a version another process built.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from service.defaults import resolve_checkpoint
from service.settings import Settings
from service.state import ServingIndex

log = logging.getLogger("cadret.service")


@dataclass
class ServingBuildResult:
    """What ``build_serving_index`` gives back: the index to serve, the store it was persisted
    in, and whether it was built now (False: loaded from the store)."""

    serving: ServingIndex
    store: object  # index.store.IndexStore
    built: bool
    catalog_checked: bool = True  # False: loaded by folder, its content not compared yet

    def make_current(self) -> None:
        """Points the store's CURRENT at this version (after the in-memory swap)."""
        if self.store.current_version() != self.serving.version:
            self.store.set_current(self.serving.version)


def build_serving_index(
    settings: Settings,
    cad_root: Path,
    checkpoint: Path,
    index_type: str,
    progress=None,
    *,
    swap_current: bool = True,
    trust_stored: bool = False,
) -> ServingBuildResult:
    """Returns a validated ServingIndex for (cad_root, checkpoint): loaded or built + persisted.

    With ``swap_current=False`` a newly built version is persisted but `CURRENT` is left for
    the caller to move (``ServingBuildResult.make_current``) once the in-memory swap is done.
    With ``trust_stored``, the store's `CURRENT` built from this folder and checkpoint is served
    without reading the catalog first (``catalog_checked`` False: the caller compares it,
    ``index.build.catalog_changes``); without such a version, as without ``trust_stored``.
    """
    from index.build import load_or_build, load_stored
    from index.store import IndexStore
    from model.checkpoint import load_checkpoint

    loaded = load_checkpoint(checkpoint)  # its encoder in eval mode
    if trust_stored:
        stored = load_stored(cad_root, loaded, settings.cache_dir, store_dir=settings.index_dir,
                             index_type=index_type, device=settings.device)
        if stored is not None:
            serving = serving_index_of(stored, loaded, checkpoint, cad_root, settings.device,
                                       settings.query_precision)
            return ServingBuildResult(serving=serving, store=IndexStore(settings.index_dir), built=False,
                                      catalog_checked=False)
    stored, result = load_or_build(
        cad_root,
        loaded,
        settings.cache_dir,
        store_dir=settings.index_dir,
        index_type=index_type,
        embed_batch=settings.embed_batch,
        validate_probes=settings.validate_probes,
        progress=progress,
        make_current=swap_current,
        checkpoint_path=checkpoint,
        device=settings.device,
    )
    serving = serving_index_of(stored, loaded, checkpoint, cad_root, settings.device, settings.query_precision)
    return ServingBuildResult(serving=serving, store=IndexStore(settings.index_dir), built=result is not None)


def load_serving_version(settings: Settings, version: str) -> ServingIndex:
    """Returns the ServingIndex of an already built ``version`` of the store: how a process
    follows a version another process built. Nothing is voxelised, embedded or re-validated:
    the store verifies every file's checksum, and the checkpoint recorded in the manifest must
    still have the content hash the index was embedded with.

    Raises:
        IndexCorruptError / IndexMismatchError: a damaged version, or a changed checkpoint.
    """
    from index.build import resolve_device
    from index.store import IndexMismatchError, IndexStore
    from model.checkpoint import load_checkpoint

    stored = IndexStore(settings.index_dir).load(version, device=resolve_device(settings.device))
    m = stored.manifest
    checkpoint = Path(m.checkpoint_path) if m.checkpoint_path else resolve_checkpoint(settings)
    if not (checkpoint / "config.json").is_file():
        # a version from another host (an imported snapshot): the configured checkpoint, if it
        # is the one the version was embedded with (checked below)
        checkpoint = resolve_checkpoint(settings)
    loaded = load_checkpoint(checkpoint)
    if loaded.content_hash != m.checkpoint_hash:
        raise IndexMismatchError(stored.path / "manifest.json", "checkpoint_hash", m.checkpoint_hash,
                                 f"{loaded.content_hash} (the checkpoint in {checkpoint})")
    return serving_index_of(stored, loaded, checkpoint, Path(m.catalog_root), settings.device,
                            settings.query_precision)


def serving_index_of(stored, loaded, checkpoint: Path, cad_root: Path, device: str = "cpu",
                     precision: str = "auto") -> ServingIndex:
    """Returns the ServingIndex of a loaded store version and the checkpoint it was embedded with
    (and that checkpoint's confidence calibration, when it has one); the query encoder on
    ``device`` (``CADRET_DEVICE``; on CUDA in half precision, as the build embeds there), on CPU
    in ``precision`` (``CADRET_QUERY_PRECISION``, ``query_encoder``)."""
    from index.build import embedding_encoder, resolve_device
    from readers.calibration import read_calibration

    device = resolve_device(device)
    try:
        calibration = read_calibration(checkpoint)
    except ValueError as exc:  # a damaged calibration costs the confidence map, not the service
        log.error("%s; confidences are the raw geometry", exc)
        calibration = None
    return ServingIndex(
        index=stored.index,
        manifest=stored.manifest,
        # queries run through the frozen graph: no GIL round trip per operator (model/encoder.py)
        encoder=query_encoder(loaded.encoder, precision, stored.index) if device == "cpu" else embedding_encoder(loaded.encoder, device),
        checkpoint_path=Path(checkpoint),
        checkpoint_record=dict(loaded.record),
        cad_root=Path(cad_root),
        calibration=calibration,
    )


PRECISION_MIN_COSINE = 0.9999
"""``auto`` keeps a bfloat16 query encoder only when its embeddings of probe CADs keep at least
this cosine with the float32 ones (the shipped checkpoint: >= 0.99997; a checkpoint with large
activations can lose more, and then stays float32)."""

PRECISION_PROBES = 16


def query_encoder(encoder, precision: str = "auto", index=None):
    """Returns the frozen CPU encoder of queries: bfloat16 when ``precision`` is "bfloat16", or
    "auto" on a CPU with native bfloat16 kernels where it embeds PRECISION_PROBES of ``index``'s
    CADs within PRECISION_MIN_COSINE of float32; float32 otherwise. The index embeddings stay
    float32 (tests/service/test_query_precision.py)."""
    from model.encoder import FrozenEncoder, cpu_bfloat16_supported

    if precision not in ("auto", "float32", "bfloat16"):
        raise ValueError(f"`precision` must be auto, float32 or bfloat16, got {precision!r}")
    if precision == "float32" or (precision == "auto" and not cpu_bfloat16_supported()):
        return FrozenEncoder(encoder)
    fast = FrozenEncoder(encoder, bfloat16=True)
    if precision == "bfloat16":
        return fast
    worst = _probe_cosine(encoder, fast, index)
    if worst < PRECISION_MIN_COSINE:
        log.info("query encoder in float32: bfloat16 embeds probe CADs at cosine %.5f (< %s)",
                 worst, PRECISION_MIN_COSINE)
        return FrozenEncoder(encoder)
    return fast


def _probe_cosine(encoder, fast, index) -> float:
    """The lowest cosine between float32 and ``fast`` embeddings of probe grids: evenly spaced
    CADs of ``index`` (their surface shells), or seeded random blobs when it holds no grids."""
    from model.encoder import embed_numpy

    r, sd = encoder.config.resolution, encoder.config.scale_dim
    if index is not None and getattr(index, "grids", None) is not None and index.size:
        rows = np.unique(np.linspace(0, index.size - 1, PRECISION_PROBES).astype(np.int64))
        occ = np.unpackbits(index.grids[rows], axis=1)[:, :r**3].reshape(-1, r, r, r).astype(bool)
        scale = np.asarray(index.scales[rows], np.float32)
    else:
        rng = np.random.default_rng(0)
        occ = rng.random((PRECISION_PROBES, r, r, r)) < 0.1
        scale = np.full((PRECISION_PROBES, sd), 1 / np.sqrt(sd), np.float32)
    a = embed_numpy(encoder, occ, scale, batch_size=len(occ), device="cpu")
    b = embed_numpy(fast, occ, scale, batch_size=len(occ), device="cpu")
    cos = (a * b).sum(1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)
    return float(cos.min())
