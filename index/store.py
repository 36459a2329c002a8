"""Persisted index: versioned folders with a manifest and checksums, a `CURRENT` pointer.

Layout of a store root::

    <root>/CURRENT                       the name of the live version (swapped with os.replace)
    <root>/versions/<version>/index.faiss   faiss.serialize_index bytes
    <root>/versions/<version>/embeddings.npy (N, E) float32, row i = id map row i
    <root>/versions/<version>/idmap.json     [CadRecord.to_json(), ...] in row order
    <root>/versions/<version>/grids.npy      (N, R^3 / 8) uint8 bit-packed CAD surface shells (re-ranking)
    <root>/versions/<version>/manifest.json  hashes, count, dimension, checksums of the above
    <root>/PINS                          JSON list of pinned versions (pruning keeps them)

A version folder is written under a temporary name, every file fsynced, then renamed into
place; only then does `CURRENT` move to it. A crash at any point leaves the previous
version live. `load` verifies every checksum before parsing anything, so a damaged file
raises `IndexCorruptError` naming it and is never loaded.

Versions are the aliases an operator works with: `describe_versions` lists them, `set_current`
makes any complete one live (a rollback; the processes of a service follow `CURRENT`), `pin`
keeps one through pruning, `snapshot` / `import_snapshot` move one between stores as a
self-checking archive (readers/snapshot.py) that is verified before it is adopted.
"""

from __future__ import annotations

import datetime as _dt
import io
import json
import os
import re
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np

from cadret.atomic import fsync_dir, write_bytes_atomic, write_text_atomic
from cadret.digest import sha256_bytes, sha256_file
from cadret.locks import locked
from index.faiss_index import CadIndex, CadRecord
from readers.snapshot import (
    SnapshotError,
    read_snapshot,
    snapshot_members,
    snapshot_size,
    stream_snapshot,
)

# 2: the bit-packed CAD grids re-ranking reads; 3: those grids are surface shells (an older
# version is rebuilt from the caches)
STORE_FORMAT = 3
FILES: tuple[str, ...] = ("index.faiss", "embeddings.npy", "idmap.json", "grids.npy")
SNAPSHOT_KIND = "index-version"  # what readers.snapshot records as the archive's kind
# the names `save` gives versions (and all an imported snapshot may use): no path, no dot first
VERSION_NAME = re.compile(r"[0-9A-Za-z][0-9A-Za-z_-]{0,79}")


class IndexCorruptError(Exception):
    """A persisted index file is missing, fails its checksum or does not parse.

    ``path`` names the file.
    """

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = str(path)
        super().__init__(f"{self.path}: {problem}")


class IndexMismatchError(Exception):
    """The persisted index was built from another checkpoint, catalog or index type.

    ``field`` names the manifest field that differs; ``path`` the manifest file.
    """

    def __init__(self, path: Path | str, field_name: str, stored: object, expected: object) -> None:
        self.path = str(path)
        self.field = field_name
        super().__init__(
            f"{self.path}: `{field_name}` is {stored!r}, expected {expected!r} (index is stale)"
        )


@dataclass(frozen=True)
class Manifest:
    """What a persisted index was built from, and the checksums of its files."""

    version: str
    checkpoint_hash: str
    checkpoint_trained: bool
    catalog_hash: str
    catalog_root: str
    count: int
    dimension: int
    index_type: str
    resolution: int
    padding: int
    build_time: str  # ISO 8601 UTC
    build_seconds: float
    skipped: list[dict] = field(default_factory=list)  # [{"path", "error"}]: meshes not indexed
    files: dict[str, dict] = field(default_factory=dict)  # name -> {"sha256", "bytes"}
    # the checkpoint folder it was embedded with ("" in stores written before it was recorded):
    # how another process of the service loads the encoder of a version it follows
    checkpoint_path: str = ""
    format: int = STORE_FORMAT

    def to_json(self) -> str:
        """Returns the manifest as indented JSON."""
        return json.dumps(asdict(self), indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> Manifest:
        """Returns the manifest stored by `to_json`; ValueError when a field is missing."""
        data = json.loads(text)
        if not isinstance(data, dict):
            raise ValueError("manifest is not a JSON object")
        names = {f for f in cls.__dataclass_fields__}
        missing = sorted(names - set(data) - {"skipped", "files", "format", "checkpoint_path"})
        if missing:
            raise ValueError(f"manifest lacks field(s) {missing}")
        return cls(**{k: v for k, v in data.items() if k in names})


@dataclass(frozen=True)
class VersionInfo:
    """One version of a store as an operator sees it (``IndexStore.describe_versions``)."""

    version: str
    live: bool  # `CURRENT` names it
    pinned: bool
    manifest: Manifest | None  # None when its manifest does not parse
    problem: str | None = None  # why the manifest does not parse


@dataclass(frozen=True)
class StoredIndex:
    """An index loaded from (or just written to) a store."""

    manifest: Manifest
    index: CadIndex
    path: Path


class IndexStore:
    """A folder of versioned, checksummed index builds with a `CURRENT` pointer."""

    def __init__(self, root: Path | str, keep: int = 3) -> None:
        if keep < 1:
            raise ValueError(f"`keep` must be >= 1, got {keep}")
        self.root = Path(root)
        self.keep = keep

    @property
    def versions_dir(self) -> Path:
        return self.root / "versions"

    @property
    def current_file(self) -> Path:
        return self.root / "CURRENT"

    def _locked(self):
        """Serialises writers (threads or processes) on this store."""
        return locked(self.root / ".lock")

    def current_version(self) -> str | None:
        """Returns the name of the live version, or None when the store is empty."""
        try:
            name = self.current_file.read_text(encoding="utf-8").strip()
        except FileNotFoundError:
            return None
        return name or None

    def list_versions(self) -> list[str]:
        """Returns the complete version folders, oldest first."""
        if not self.versions_dir.is_dir():
            return []
        return sorted(
            p.name for p in self.versions_dir.iterdir() if p.is_dir() and not p.name.startswith(".")
        )

    # ------------------------------------------------------------------ write
    def save(
        self,
        index: CadIndex,
        *,
        checkpoint_hash: str,
        checkpoint_trained: bool,
        catalog_hash: str,
        catalog_root: str,
        resolution: int,
        padding: int,
        build_seconds: float = 0.0,
        skipped: list[dict] | None = None,
        make_current: bool = True,
        checkpoint_path: str = "",
    ) -> StoredIndex:
        """Writes ``index`` as a new version; moves `CURRENT` to it when ``make_current``."""
        now = _dt.datetime.now(_dt.UTC)
        tag = sha256_bytes(f"{catalog_hash}:{checkpoint_hash}:{index.index_type}".encode())[:8]
        blobs: dict[str, bytes] = {}
        blobs["index.faiss"] = index.faiss_bytes()
        buf = io.BytesIO()
        np.save(buf, index.embeddings.astype(np.float32))
        blobs["embeddings.npy"] = buf.getvalue()
        blobs["idmap.json"] = json.dumps([r.to_json() for r in index.records]).encode("utf-8")
        if index.grids is None:
            raise ValueError("the index holds no CAD grids (`grids`): re-ranking needs them")
        buf = io.BytesIO()
        np.save(buf, index.grids)
        blobs["grids.npy"] = buf.getvalue()
        files = {n: {"sha256": sha256_bytes(b), "bytes": len(b)} for n, b in blobs.items()}

        with self._locked():
            version = f"{now.strftime('%Y%m%dT%H%M%S%fZ')}-{tag}"
            while (self.versions_dir / version).exists():
                time.sleep(1e-3)
                now = _dt.datetime.now(_dt.UTC)
                version = f"{now.strftime('%Y%m%dT%H%M%S%fZ')}-{tag}"
            manifest = Manifest(
                version=version,
                checkpoint_hash=checkpoint_hash,
                checkpoint_trained=bool(checkpoint_trained),
                catalog_hash=catalog_hash,
                catalog_root=str(catalog_root),
                count=index.size,
                dimension=index.dimension,
                index_type=index.index_type,
                resolution=int(resolution),
                padding=int(padding),
                build_time=now.isoformat(timespec="seconds").replace("+00:00", "Z"),
                build_seconds=float(build_seconds),
                skipped=list(skipped or []),
                files=files,
                checkpoint_path=str(checkpoint_path),
            )
            self.versions_dir.mkdir(parents=True, exist_ok=True)
            tmp = self.versions_dir / f".tmp-{version}"
            tmp.mkdir()
            try:
                for name, data in blobs.items():
                    write_bytes_atomic(tmp / name, data)
                write_text_atomic(tmp / "manifest.json", manifest.to_json())
                final = self.versions_dir / version
                os.replace(tmp, final)
                fsync_dir(self.versions_dir)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
            if make_current:
                write_text_atomic(self.current_file, version + "\n")
                self._prune(version)
        return StoredIndex(manifest=manifest, index=index, path=self.versions_dir / version)

    def set_current(self, version: str) -> None:
        """Moves `CURRENT` to an existing version (atomic)."""
        if not (self.versions_dir / version / "manifest.json").is_file():
            raise ValueError(f"`version` {version!r} is not a complete version in {self.root}")
        with self._locked():
            write_text_atomic(self.current_file, version + "\n")
            self._prune(version)

    def _prune(self, current: str) -> None:
        """Deletes old versions beyond ``keep`` (never the current one nor a pinned one; pins
        do not count against ``keep``) and stale temp folders."""
        pinned = self.pinned()
        versions = [v for v in self.list_versions() if v != current and v not in pinned]
        for old in versions[: max(0, len(versions) - (self.keep - 1))]:
            shutil.rmtree(self.versions_dir / old, ignore_errors=True)
        for tmp in self.versions_dir.glob(".tmp-*"):
            shutil.rmtree(tmp, ignore_errors=True)

    def clean(self, orphans: bool = True) -> list[str]:
        """Deletes what killed writers left behind, under the writer lock; returns the names.

        Always the ``.tmp-*`` folders (a save holds the lock while its folder exists, so none
        under the lock is in use). With ``orphans`` also the versions that never became
        current: written after `CURRENT` last moved (a rebuild killed between its save and
        moving `CURRENT`); pass False while a rebuild may be between the two. Then the old
        versions beyond ``keep``. A store without a `CURRENT` keeps its versions."""
        removed: list[str] = []
        if not self.versions_dir.is_dir():
            return removed
        with self._locked():
            for tmp in sorted(self.versions_dir.glob(".tmp-*")):
                shutil.rmtree(tmp, ignore_errors=True)
                removed.append(tmp.name)
            current = self.current_version()
            if current is None or not (self.versions_dir / current).is_dir():
                return removed
            if orphans:
                moved = self.current_file.stat().st_mtime_ns
                for version in self.list_versions():
                    # a version that was ever current was written before CURRENT last moved
                    if version != current and (self.versions_dir / version).stat().st_mtime_ns > moved:
                        shutil.rmtree(self.versions_dir / version, ignore_errors=True)
                        removed.append(version)
            before = set(self.list_versions())
            self._prune(current)
            removed += sorted(before - set(self.list_versions()))
        return removed

    # ------------------------------------------------------------------- read
    def load(
        self,
        version: str | None = None,
        *,
        expected_checkpoint_hash: str | None = None,
        expected_catalog_hash: str | None = None,
        expected_index_type: str | None = None,
        expected_catalog_root: str | None = None,
        device: str = "cpu",
    ) -> StoredIndex:
        """Returns the verified index of ``version`` (default: `CURRENT`), its embeddings, grids
        and FAISS codes memory-mapped from the version's files; ``device`` as ``CadIndex``'s.

        Raises:
            FileNotFoundError: the store holds no current version.
            IndexMismatchError: the manifest differs from an expected hash or type.
            IndexCorruptError: a file is missing, fails its checksum or does not parse.
        """
        version = version or self.current_version()
        if version is None:
            raise FileNotFoundError(f"{self.current_file}: no index has been built yet")
        return self._read_folder(
            self.versions_dir / version,
            expected_checkpoint_hash=expected_checkpoint_hash,
            expected_catalog_hash=expected_catalog_hash,
            expected_index_type=expected_index_type,
            expected_catalog_root=expected_catalog_root,
            device=device,
        )

    @staticmethod
    def _read_folder(
        folder: Path,
        *,
        expected_checkpoint_hash: str | None = None,
        expected_catalog_hash: str | None = None,
        expected_index_type: str | None = None,
        expected_catalog_root: str | None = None,
        device: str = "cpu",
    ) -> StoredIndex:
        """Returns the verified index of a version folder (``load``'s checks, any folder)."""
        manifest_path = folder / "manifest.json"
        try:
            manifest = Manifest.from_json(manifest_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise IndexCorruptError(manifest_path, "missing") from None
        except (OSError, ValueError, TypeError, UnicodeDecodeError) as exc:
            raise IndexCorruptError(manifest_path, f"does not parse ({exc})") from None
        if manifest.format != STORE_FORMAT:
            raise IndexMismatchError(manifest_path, "format", manifest.format, STORE_FORMAT)
        for name, stored, expected in (
            ("checkpoint_hash", manifest.checkpoint_hash, expected_checkpoint_hash),
            ("catalog_hash", manifest.catalog_hash, expected_catalog_hash),
            ("index_type", manifest.index_type, expected_index_type),
            ("catalog_root", manifest.catalog_root, expected_catalog_root),
        ):
            if expected is not None and stored != expected:
                raise IndexMismatchError(manifest_path, name, stored, expected)

        for name in FILES:
            path = folder / name
            meta = manifest.files.get(name)
            if not isinstance(meta, dict) or "sha256" not in meta:
                raise IndexCorruptError(manifest_path, f"no checksum for {name}")
            try:
                digest = sha256_file(path)  # streamed: the large files are mapped, never read whole
            except FileNotFoundError:
                raise IndexCorruptError(path, "missing") from None
            if digest != meta["sha256"]:
                raise IndexCorruptError(path, "checksum mismatch (file damaged)")

        # the large arrays are memory-mapped, not copied: the processes serving one version
        # share their pages (a version folder is never modified, only deleted once unused)
        try:
            fidx = CadIndex.faiss_from_file(folder / "index.faiss")
        except ValueError as exc:
            raise IndexCorruptError(folder / "index.faiss", str(exc)) from None
        try:
            emb = np.load(folder / "embeddings.npy", mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise IndexCorruptError(folder / "embeddings.npy", f"does not parse ({exc})") from None
        try:
            grids = np.load(folder / "grids.npy", mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise IndexCorruptError(folder / "grids.npy", f"does not parse ({exc})") from None
        try:
            records = [CadRecord.from_json(r) for r in json.loads((folder / "idmap.json").read_bytes())]
        except (ValueError, TypeError) as exc:
            raise IndexCorruptError(folder / "idmap.json", f"does not parse ({exc})") from None
        if len(records) != manifest.count or emb.shape != (manifest.count, manifest.dimension):
            raise IndexCorruptError(
                manifest_path,
                f"count/dimension {manifest.count}x{manifest.dimension} disagree with the files "
                f"({len(records)} ids, embeddings {emb.shape})",
            )
        try:
            index = CadIndex(emb, records, manifest.index_type, faiss_index=fidx, grids=grids, device=device)
        except ValueError as exc:
            raise IndexCorruptError(folder / "index.faiss", str(exc)) from None
        return StoredIndex(manifest=manifest, index=index, path=folder)

    # -------------------------------------------------- versions, pins, snapshots (operators)
    @property
    def pins_file(self) -> Path:
        return self.root / "PINS"

    def pinned(self) -> set[str]:
        """Returns the pinned versions (an unreadable PINS file pins nothing, and says so)."""
        try:
            data = json.loads(self.pins_file.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return set()
        except (OSError, ValueError) as exc:
            import logging

            logging.getLogger("cadret.index").warning("%s does not parse (%s): no version pinned",
                                                      self.pins_file, exc)
            return set()
        return {v for v in data if isinstance(v, str)} if isinstance(data, list) else set()

    def _require_version(self, version: str) -> Path:
        """Returns the folder of a complete version; KeyError (naming it) otherwise."""
        folder = self.versions_dir / version
        if not VERSION_NAME.fullmatch(version) or not (folder / "manifest.json").is_file():
            raise KeyError(f"no version {version!r} in {self.root}")
        return folder

    def pin(self, version: str, pinned: bool = True) -> None:
        """Pins ``version`` (pruning keeps it) or, with ``pinned=False``, unpins it.

        Raises KeyError when pinning a version the store does not hold (unpinning one that is
        gone is allowed: it clears a stale pin)."""
        with self._locked():
            pins = self.pinned()
            if pinned:
                self._require_version(version)
                pins.add(version)
            else:
                pins.discard(version)
            write_text_atomic(self.pins_file, json.dumps(sorted(pins)) + "\n")

    def describe_versions(self) -> list[VersionInfo]:
        """Returns every complete version, oldest first, with its manifest and live/pin flags."""
        current, pins = self.current_version(), self.pinned()
        out = []
        for version in self.list_versions():
            path = self.versions_dir / version / "manifest.json"
            manifest, problem = None, None
            try:
                manifest = Manifest.from_json(path.read_text(encoding="utf-8"))
            except FileNotFoundError:
                continue  # being deleted by a prune, or no version at all
            except (OSError, ValueError, TypeError, UnicodeDecodeError) as exc:
                problem = f"{path}: does not parse ({exc})"
            out.append(VersionInfo(version, version == current, version in pins, manifest, problem))
        return out

    def snapshot(self, version: str) -> tuple[int, Iterator[bytes]]:
        """Returns (byte length, chunks) of a self-checking archive of ``version``.

        The version's files are checked against its manifest's checksums first, so a damaged
        version is never exported. Raises KeyError (no such version), IndexCorruptError
        (damaged), IndexMismatchError (another store format)."""
        folder = self._require_version(version)
        manifest_path = folder / "manifest.json"
        try:
            manifest = Manifest.from_json(manifest_path.read_text(encoding="utf-8"))
        except (OSError, ValueError, TypeError, UnicodeDecodeError) as exc:
            raise IndexCorruptError(manifest_path, f"does not parse ({exc})") from None
        if manifest.format != STORE_FORMAT:
            raise IndexMismatchError(manifest_path, "format", manifest.format, STORE_FORMAT)
        try:  # hashed while read, one file at a time: no file is held in memory
            members = snapshot_members({n: folder / n for n in ("manifest.json", *FILES)})
        except FileNotFoundError as exc:
            raise IndexCorruptError(exc.filename, "missing") from None
        for member in members[1:]:
            if manifest.files.get(member.name, {}).get("sha256") != member.sha256:
                raise IndexCorruptError(member.path, "checksum mismatch (file damaged)")
        info = {"version": version, "store_format": STORE_FORMAT, "count": manifest.count,
                "checkpoint_hash": manifest.checkpoint_hash, "catalog_hash": manifest.catalog_hash}
        return snapshot_size(SNAPSHOT_KIND, info, members), stream_snapshot(SNAPSHOT_KIND, info, members)

    def import_snapshot(self, source: Path | BinaryIO, max_bytes: int | None = None,
                        accept: Callable[[Manifest], None] | None = None) -> tuple[Manifest, bool]:
        """Verifies the snapshot archive ``source`` and adds its version to the store (not
        live: ``set_current`` makes it so). Returns (its manifest, True when it was added;
        False when the store already held that version with the same files). ``accept``, when
        given, sees the verified manifest before anything is adopted and refuses by raising.

        Raises:
            SnapshotError: "foreign" (no snapshot of an index version, another store format)
                or "damaged" (checksums, sizes, members; files that do not load as an index).
            FileExistsError: the store holds another version of that name.
        """
        self.versions_dir.mkdir(parents=True, exist_ok=True)
        # beside versions/ (one file system for the rename), out of reach of `_prune`
        tmp = self.root / ".imports" / f"{os.getpid()}-{os.urandom(4).hex()}"
        tmp.mkdir(parents=True)
        try:
            meta = read_snapshot(source, SNAPSHOT_KIND, tmp, max_bytes)
            if meta.get("store_format") != STORE_FORMAT:
                raise SnapshotError("foreign", f"a snapshot of store format {meta.get('store_format')!r}; "
                                    f"this store reads format {STORE_FORMAT}")
            version = meta.get("version")
            if not isinstance(version, str) or not VERSION_NAME.fullmatch(version):
                raise SnapshotError("damaged", f"the snapshot names no usable version ({version!r})")
            try:
                stored = self._read_folder(tmp)
            except (IndexCorruptError, IndexMismatchError) as exc:
                member = Path(exc.path).name
                raise SnapshotError("damaged", f"{member}: {str(exc).split(': ', 1)[-1]}", member) from None
            if stored.manifest.version != version:
                raise SnapshotError("damaged", f"manifest.json names version {stored.manifest.version!r}, "
                                    f"the snapshot {version!r}", "manifest.json")
            if accept is not None:
                accept(stored.manifest)
            with self._locked():
                final = self.versions_dir / version
                if (final / "manifest.json").is_file():
                    if Manifest.from_json((final / "manifest.json").read_text("utf-8")).files != stored.manifest.files:
                        raise FileExistsError(f"the store already holds another version named {version!r}")
                    return stored.manifest, False
                for name in os.listdir(tmp):
                    with open(tmp / name, "rb") as handle:  # durable before the rename, as `save`
                        os.fsync(handle.fileno())
                fsync_dir(tmp)
                os.replace(tmp, final)
                fsync_dir(self.versions_dir)
            return stored.manifest, True
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


def _mapping(array):
    """Returns (the mmap.mmap under `array`, the offset of its first byte there), or None."""
    import mmap

    base = array
    while base is not None and not isinstance(getattr(base, "_mmap", None), mmap.mmap):
        base = getattr(base, "base", None)
    if base is None:
        return None
    mm = base._mmap
    start = np.frombuffer(mm, dtype=np.uint8).ctypes.data  # the mapping's first byte
    return mm, array.ctypes.data - start


def _row_ranges(first: int, row_bytes: int, rows: np.ndarray, page: int) -> list[tuple[int, int]]:
    """Page-aligned (start, length) byte ranges of a mapping covering each of `rows`, whose row 0
    starts `first` bytes into the mapping."""
    starts = first + np.unique(np.asarray(rows, dtype=np.int64)) * row_bytes
    aligned = starts - starts % page
    return list(zip(aligned.tolist(), (starts + row_bytes - aligned).tolist(), strict=True))


def prefetch_rows(array, rows: np.ndarray) -> int:
    """Asks the kernel to read the pages of `array[rows]` ahead (MADV_WILLNEED) when `array` is
    memory-mapped and C-contiguous; returns the number of rows advised (0 otherwise).

    A gather from a mapped file faults its pages in one at a time; advised first, the reads of
    every row are in flight together, so a catalog whose grids are not in the page cache pays
    about one disk round trip per request instead of one per row.
    """
    import mmap

    found = _mapping(array) if isinstance(array, np.ndarray) and array.flags.c_contiguous else None
    if found is None or not hasattr(mmap, "MADV_WILLNEED") or array.ndim == 0:
        return 0
    mm, first = found
    ranges = _row_ranges(first, array.strides[0], rows, mmap.PAGESIZE)
    for start, length in ranges:
        mm.madvise(mmap.MADV_WILLNEED, start, length)
    return len(ranges)
