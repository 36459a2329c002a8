"""Self-checking snapshot archives: a tar whose first member lists every other one with its
sha256 and size.

Layout (plain ustar, members in this order, nothing else)::

    SNAPSHOT.json   {"snapshot": "cadret", "kind": <what it holds>, "meta": {...},
                     "members": {name: {"sha256", "bytes"}, ...}}
    <name>          one regular file per entry of "members" (flat names, no folders)

The archive is byte-deterministic (members in the listed order, mtime 0, owner 0, mode
0644), so one set of files always gives the same bytes. ``stream_snapshot`` yields it chunk
by chunk without holding a file in memory; ``read_snapshot`` verifies an archive while it
extracts it (first member, kind, names, types, sizes, checksums, nothing missing or extra)
and raises ``SnapshotError`` naming the member at fault.
"""

from __future__ import annotations

import hashlib
import json
import re
import tarfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from cadret.digest import sha256_file

MANIFEST_NAME = "SNAPSHOT.json"
MARKER = "cadret"
CHUNK = 1 << 20
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


class SnapshotError(Exception):
    """An archive that is not a snapshot of the expected kind (``problem`` "foreign") or one
    that is damaged (``problem`` "damaged"); ``member`` names the member at fault, if any."""

    def __init__(self, problem: str, message: str, member: str | None = None) -> None:
        self.problem = problem
        self.member = member
        super().__init__(message)


@dataclass(frozen=True)
class Member:
    """A file to put into a snapshot, with its checksum and size."""

    name: str
    path: Path
    sha256: str
    bytes: int


def snapshot_members(files: dict[str, Path]) -> list[Member]:
    """Returns the members for ``files`` (name -> path), hashing each file once."""
    members = []
    for name, path in files.items():
        if not _NAME.fullmatch(name) or name == MANIFEST_NAME:
            raise ValueError(f"snapshot member name {name!r} is not a plain file name")
        members.append(Member(name, Path(path), sha256_file(path), Path(path).stat().st_size))
    return members


def _header(name: str, size: int) -> bytes:
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode, info.type = size, 0, 0o644, tarfile.REGTYPE
    return info.tobuf(format=tarfile.USTAR_FORMAT)


def _padding(size: int) -> bytes:
    return b"\0" * (-size % tarfile.BLOCKSIZE)


def _manifest_bytes(kind: str, meta: dict, members: list[Member]) -> bytes:
    return json.dumps(
        {"snapshot": MARKER, "kind": kind, "meta": meta,
         "members": {m.name: {"sha256": m.sha256, "bytes": m.bytes} for m in members}},
        indent=2, sort_keys=True,
    ).encode("utf-8")


def snapshot_size(kind: str, meta: dict, members: list[Member]) -> int:
    """Returns the byte length ``stream_snapshot`` will yield (a Content-Length)."""
    def block(n: int) -> int:
        return tarfile.BLOCKSIZE + n + (-n % tarfile.BLOCKSIZE)

    total = block(len(_manifest_bytes(kind, meta, members))) + sum(block(m.bytes) for m in members)
    total += 2 * tarfile.BLOCKSIZE
    return total + (-total % tarfile.RECORDSIZE)


def stream_snapshot(kind: str, meta: dict, members: list[Member]) -> Iterator[bytes]:
    """Yields the archive of ``members`` in chunks of at most 1 MiB.

    Raises:
        SnapshotError: a file changed size since ``snapshot_members`` hashed it.
    """
    manifest = _manifest_bytes(kind, meta, members)
    total = 0
    for name, size, source in [(MANIFEST_NAME, len(manifest), None)] + [
        (m.name, m.bytes, m.path) for m in members
    ]:
        yield _header(name, size)
        if source is None:
            yield manifest
        else:
            sent = 0
            with open(source, "rb") as handle:
                while sent < size and (chunk := handle.read(min(CHUNK, size - sent))):
                    sent += len(chunk)
                    yield chunk
            if sent != size:
                raise SnapshotError("damaged", f"{source} shrank while it was archived", name)
        yield _padding(size)
        total += tarfile.BLOCKSIZE + size + len(_padding(size))
    end = 2 * tarfile.BLOCKSIZE
    yield b"\0" * (end + (-(total + end) % tarfile.RECORDSIZE))


def write_snapshot(path: Path, kind: str, meta: dict, members: list[Member]) -> None:
    """Writes the archive to ``path`` (atomically: see cadret.atomic)."""
    from cadret.atomic import atomic_write

    with atomic_write(path, "wb", permissions=0o666) as handle:
        for chunk in stream_snapshot(kind, meta, members):
            handle.write(chunk)


def read_snapshot(source: Path | BinaryIO, kind: str, dest: Path, max_bytes: int | None = None) -> dict:
    """Verifies the snapshot in ``source`` while extracting its members into the existing
    folder ``dest``; returns its ``meta``.

    Raises:
        SnapshotError: "foreign" when it is no tar, or no cadret snapshot of ``kind``;
            "damaged" when a member is missing, extra, not a regular file, of another size
            or checksum, when the archive is truncated, or larger than ``max_bytes``.
    """
    handle = open(source, "rb") if isinstance(source, (str, Path)) else source
    try:
        return _read(handle, kind, Path(dest), max_bytes)
    finally:
        if handle is not source:
            handle.close()


def _read(handle: BinaryIO, kind: str, dest: Path, max_bytes: int | None) -> dict:
    try:
        archive = tarfile.open(fileobj=handle, mode="r|")
    except tarfile.TarError as exc:
        raise SnapshotError("foreign", f"not a tar archive ({exc})") from None
    listed: dict[str, dict] | None = None
    meta: dict = {}
    seen: set[str] = set()
    total = 0
    try:
        for info in archive:
            if listed is None:
                listed, meta = _read_manifest(archive, info, kind)
                continue
            name = info.name
            if name not in listed:
                raise SnapshotError("damaged", f"member {name!r} is not listed in {MANIFEST_NAME}", name)
            if name in seen:
                raise SnapshotError("damaged", f"member {name!r} appears twice", name)
            if not info.isreg():
                raise SnapshotError("damaged", f"member {name!r} is not a regular file", name)
            if info.size != listed[name]["bytes"]:
                raise SnapshotError("damaged", f"member {name!r} has {info.size} bytes, "
                                    f"{listed[name]['bytes']} listed", name)
            total += info.size
            if max_bytes is not None and total > max_bytes:
                raise SnapshotError("damaged", f"the members exceed {max_bytes} bytes", name)
            digest = hashlib.sha256()
            reader = archive.extractfile(info)
            with open(dest / name, "wb") as out:
                while chunk := reader.read(CHUNK):
                    digest.update(chunk)
                    out.write(chunk)
            if digest.hexdigest() != listed[name]["sha256"]:
                raise SnapshotError("damaged", f"member {name!r} fails its sha256 checksum", name)
            seen.add(name)
    except tarfile.TarError as exc:  # a cut or corrupted tar stream
        if listed is None:
            raise SnapshotError("foreign", f"not a tar archive ({exc})") from None
        raise SnapshotError("damaged", f"the archive is truncated or corrupt ({exc})") from None
    except EOFError:
        raise SnapshotError("damaged", "the archive ends inside a member (truncated)") from None
    if listed is None:
        raise SnapshotError("foreign", f"an empty tar archive (no {MANIFEST_NAME})")
    missing = sorted(set(listed) - seen)
    if missing:
        raise SnapshotError("damaged", f"member(s) {missing} listed in {MANIFEST_NAME} are missing",
                            missing[0])
    return meta


def _read_manifest(archive: tarfile.TarFile, info: tarfile.TarInfo, kind: str) -> tuple[dict, dict]:
    if info.name != MANIFEST_NAME or not info.isreg() or info.size > CHUNK:
        raise SnapshotError("foreign", f"the archive does not start with {MANIFEST_NAME} "
                            f"(first member {info.name!r}): not a cadret snapshot")
    try:
        data = json.loads(archive.extractfile(info).read().decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise SnapshotError("damaged", f"{MANIFEST_NAME} does not parse ({exc})", MANIFEST_NAME) from None
    if not isinstance(data, dict) or data.get("snapshot") != MARKER:
        raise SnapshotError("foreign", f"{MANIFEST_NAME} is not a cadret snapshot manifest")
    if data.get("kind") != kind:
        raise SnapshotError("foreign", f"a snapshot of {data.get('kind')!r}, expected {kind!r}")
    members = data.get("members")
    if not isinstance(members, dict) or not all(
        isinstance(k, str) and _NAME.fullmatch(k) and k != MANIFEST_NAME and isinstance(v, dict)
        and isinstance(v.get("sha256"), str) and isinstance(v.get("bytes"), int)
        for k, v in members.items()
    ):
        raise SnapshotError("damaged", f"{MANIFEST_NAME}: `members` is not a map of plain names "
                            "to {sha256, bytes}", MANIFEST_NAME)
    meta = data.get("meta")
    return members, meta if isinstance(meta, dict) else {}
