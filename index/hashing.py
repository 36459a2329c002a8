"""Content hashes of files, memoised by (size, mtime) so a warm start reads no mesh twice."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

from cadret.atomic import write_text_atomic
from cadret.digest import sha256_bytes, sha256_file  # noqa: F401  (index.hashing API)


class FileHasher:
    """Content hashes keyed by absolute path (as spelled, not resolved), reused while
    (size, mtime_ns, inode) is unchanged.

    The memo is a JSON file (``memo_path``); like git's index, a file whose stat is unchanged
    is assumed unchanged. ``memo_path=None`` hashes every file every time.
    """

    def __init__(self, memo_path: Path | str | None = None) -> None:
        self.memo_path = Path(memo_path) if memo_path is not None else None
        self._lock = threading.Lock()
        self._memo: dict[str, list] = {}
        self._dirty = False
        self.hashed = 0  # files actually read (for tests and logs)
        if self.memo_path is not None and self.memo_path.is_file():
            try:
                loaded = json.loads(self.memo_path.read_text(encoding="utf-8"))
                if isinstance(loaded, dict):
                    self._memo = loaded
            except (OSError, ValueError):
                self._memo = {}  # a damaged memo only costs re-hashing

    def hash(self, path: Path | str) -> str:
        """Returns the sha256 of ``path``'s content."""
        # the memo key is the absolute path as spelled (no syscall; `Path.resolve` took 0.46 s for
        # 3,049 meshes, most of a warm start's catalog check); the file itself is what is
        # stat'ed and read, and the stamp (with the inode) decides whether a memo entry is its
        key = os.path.abspath(path)
        st = os.stat(path)
        stamp = [st.st_size, st.st_mtime_ns, st.st_ino]
        with self._lock:
            hit = self._memo.get(key)
        if hit is not None and hit[:3] == stamp:
            return str(hit[3])
        digest = sha256_file(path)
        with self._lock:
            self._memo[key] = [*stamp, digest]
            self._dirty = True
            self.hashed += 1
        return digest

    def save(self) -> None:
        """Writes the memo atomically (when it changed)."""
        if self.memo_path is None or not self._dirty:
            return
        with self._lock:
            text = json.dumps(self._memo, sort_keys=True)
            self._dirty = False
        write_text_atomic(self.memo_path, text)
