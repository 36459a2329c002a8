"""Building and loading the index a process serves: a ``ServingIndex`` from the store.

``build_serving_index`` is what startup and a rebuild job do (load the store's version when it
matches the CAD folder and checkpoint, else build, validate and persist a new one);
``load_serving_version`` is how a process follows a version another process built.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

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
) -> ServingBuildResult:
    """Returns a validated ServingIndex for (cad_root, checkpoint): loaded or built + persisted.

    With ``swap_current=False`` a newly built version is persisted but `CURRENT` is left for
    the caller to move (``ServingBuildResult.make_current``) once the in-memory swap is done.
    """
    from index.build import load_or_build
    from index.store import IndexStore
    from model.checkpoint import load_checkpoint

    loaded = load_checkpoint(checkpoint)  # its encoder in eval mode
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
    )
    serving = serving_index_of(stored, loaded, checkpoint, cad_root)
    return ServingBuildResult(serving=serving, store=IndexStore(settings.index_dir), built=result is not None)


def load_serving_version(settings: Settings, version: str) -> ServingIndex:
    """Returns the ServingIndex of an already built ``version`` of the store: how a process
    follows a version another process built. Nothing is voxelised, embedded or re-validated:
    the store verifies every file's checksum, and the checkpoint recorded in the manifest must
    still have the content hash the index was embedded with.

    Raises:
        IndexCorruptError / IndexMismatchError: a damaged version, or a changed checkpoint.
    """
    from index.store import IndexMismatchError, IndexStore
    from model.checkpoint import load_checkpoint

    stored = IndexStore(settings.index_dir).load(version)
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
    return serving_index_of(stored, loaded, checkpoint, Path(m.catalog_root))


def serving_index_of(stored, loaded, checkpoint: Path, cad_root: Path) -> ServingIndex:
    """Returns the ServingIndex of a loaded store version and the checkpoint it was embedded with
    (and that checkpoint's confidence calibration, when it has one)."""
    from model.encoder import FrozenEncoder
    from readers.calibration import read_calibration

    try:
        calibration = read_calibration(checkpoint)
    except ValueError as exc:  # a damaged calibration costs the confidence map, not the service
        log.error("%s; confidences are the raw geometry", exc)
        calibration = None
    return ServingIndex(
        index=stored.index,
        manifest=stored.manifest,
        # queries run through the frozen graph: no GIL round trip per operator (model/encoder.py)
        encoder=FrozenEncoder(loaded.encoder),
        checkpoint_path=Path(checkpoint),
        checkpoint_record=dict(loaded.record),
        cad_root=Path(cad_root),
        calibration=calibration,
    )
