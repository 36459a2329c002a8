"""Index versions as aliases: list, roll back, pin, export and import them (admin).

The store (index/store.py) keeps the last versions and a ``CURRENT`` pointer that every
process of the service follows (service/session.py). A rollback makes a stored version live
the way a rebuild does: this process loads it (checksums verified, nothing re-embedded) and
swaps its snapshot in, then ``CURRENT`` moves and the other processes follow, so each answer
still comes from one version. Rollbacks and rebuilds exclude each other through the rebuild
jobs' lock (a 409 while a job runs). Snapshots are the store's self-checking archives; an
uploaded one is verified and adopted as a version that is not live until rolled to.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from index.store import IndexCorruptError, IndexMismatchError, IndexStore, Manifest, VersionInfo
from readers.snapshot import SnapshotError
from service.defaults import resolve_checkpoint
from service.errors import (
    JobRunningError,
    NotFoundError,
    VersionConflictError,
    VersionUnusableError,
)
from service.serving_index import load_serving_version

log = logging.getLogger("cadret.service")


def store_of(settings) -> IndexStore:
    """Returns the service's index store."""
    return IndexStore(settings.index_dir)


def version_entry(info: VersionInfo, served: str | None) -> dict:
    """Returns the API form (schemas.VersionEntry) of one stored version."""
    m: Manifest | None = info.manifest
    return {
        "version": info.version,
        "live": info.live,
        "pinned": info.pinned,
        "served": info.version == served,
        "count": m.count if m else None,
        "checkpoint_hash": m.checkpoint_hash if m else None,
        "catalog_hash": m.catalog_hash if m else None,
        "index_type": m.index_type if m else None,
        "created": m.build_time if m else None,
        "problem": info.problem,
    }


def describe(settings, served: str | None) -> dict:
    """Returns the API form (schemas.VersionList) of the store's versions."""
    store = store_of(settings)
    versions = [version_entry(i, served) for i in store.describe_versions()]
    return {"count": len(versions), "live": store.current_version(), "keep": store.keep,
            "versions": versions, "pid": os.getpid()}


def find(settings, version: str, served: str | None) -> dict:
    """Returns one version's entry; NotFoundError naming it."""
    for info in store_of(settings).describe_versions():
        if info.version == version:
            return version_entry(info, served)
    raise NotFoundError(f"no index version {version!r} in the store", "version")


def rollback(settings, holder, jobs, metrics, version: str) -> dict:
    """Makes the stored ``version`` live in this process, then in the store's ``CURRENT``
    (the other processes follow); blocking (run it in a thread). Returns schemas.RollbackResult.

    Raises:
        NotFoundError (404), JobRunningError (409: a rebuild runs), VersionUnusableError (409:
        the version is damaged or its checkpoint cannot be loaded here).
    """
    store = store_of(settings)
    if version not in store.list_versions():
        raise NotFoundError(f"no index version {version!r} in the store", "version")
    lock = jobs.files.try_lock()  # no rebuild may move CURRENT meanwhile, in any process
    if lock is None:
        raise JobRunningError(f"rebuild job {jobs.files.running() or 'of another process'} is running: "
                              "roll back once it has finished")
    try:
        current = holder.current
        if current is not None and current.version == version and store.current_version() == version:
            return {"version": version, "previous": version, "changed": False}
        try:
            new = load_serving_version(settings, version)
        except (IndexCorruptError, IndexMismatchError, OSError, ValueError) as exc:
            raise VersionUnusableError(f"version {version!r} cannot go live: {exc}", "version") from None
        with jobs.swap_lock:
            old = holder.swap(new)
            store.set_current(version)
        metrics.set_index(new.version, new.index.size, new.index.index_type, new.trained)
        metrics.index_swaps.inc()
        metrics.rollbacks.inc()
        log.info("rollback: index %s -> %s (%d CADs)", old.version if old else None, version, new.index.size)
        return {"version": version, "previous": old.version if old else None, "changed": True}
    finally:
        lock.close()


def set_pin(settings, version: str, pinned: bool, served: str | None) -> dict:
    """Pins or unpins ``version``; returns its entry. NotFoundError for an unknown version."""
    try:
        store_of(settings).pin(version, pinned)
    except KeyError:
        raise NotFoundError(f"no index version {version!r} in the store", "version") from None
    if not pinned and version not in store_of(settings).list_versions():
        raise NotFoundError(f"no index version {version!r} in the store (a stale pin was cleared)", "version")
    return find(settings, version, served)


def import_upload(settings, upload: Path, served: str | None) -> tuple[dict, bool]:
    """Verifies the snapshot file ``upload`` and adds its version to the store; refuses one
    embedded with a checkpoint this service cannot load (it could never go live here).
    Returns (the version's entry, added). Blocking (run it in a thread).

    Raises:
        SnapshotError (422), VersionConflictError (409).
    """
    def accept(manifest: Manifest) -> None:
        if not _checkpoint_available(settings, manifest):
            raise SnapshotError("foreign", f"version {manifest.version} was embedded with checkpoint "
                                f"{manifest.checkpoint_hash[:16]}..., which this service does not have "
                                f"(neither CADRET_CHECKPOINT nor {manifest.checkpoint_path or 'a recorded path'})")

    try:
        manifest, added = store_of(settings).import_snapshot(upload, max_bytes=settings.max_snapshot_bytes,
                                                             accept=accept)
    except FileExistsError as exc:
        raise VersionConflictError(str(exc), "body") from None
    return find(settings, manifest.version, served), added


def _checkpoint_available(settings, manifest: Manifest) -> bool:
    """Whether the checkpoint recorded in ``manifest``, or the configured one, has its hash."""
    from model.checkpoint import load_checkpoint

    for candidate in (manifest.checkpoint_path, resolve_checkpoint(settings)):
        if candidate and Path(candidate).is_dir():
            try:
                if load_checkpoint(Path(candidate)).content_hash == manifest.checkpoint_hash:
                    return True
            except (OSError, ValueError, KeyError):
                continue
    return False
