"""Exclusive advisory file locks (``flock``), between threads and between processes.

The one implementation behind the index store's writer lock, the service's start-up lock and
its rebuild-job lock (standard library only). A ``flock`` belongs to an open file, so two
opens of the same path exclude each other even inside one process, and the kernel releases
the lock when its process dies.
"""

from __future__ import annotations

import fcntl
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO


def _open_locked(path: Path | str, wait: bool) -> BinaryIO | None:
    """Returns ``path`` opened and exclusively locked, waiting for the lock when ``wait``,
    else None at once while someone else holds it. Creates the file and its folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fh = open(path, "a+b")
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        return None
    except BaseException:
        fh.close()
        raise
    return fh


def try_lock(path: Path | str) -> BinaryIO | None:
    """Returns ``path`` opened and exclusively locked (closing it releases the lock), or None
    at once while someone else holds it. Creates the file and its folder when missing."""
    return _open_locked(path, wait=False)


def is_locked(path: Path | str) -> bool:
    """Returns True while someone holds the lock of ``path``."""
    fh = try_lock(path)
    if fh is None:
        return True
    fh.close()
    return False


@contextmanager
def locked(path: Path | str, on_wait: Callable[[], None] | None = None) -> Iterator[None]:
    """Holds the exclusive lock of ``path``, waiting for it; ``on_wait()`` is called once
    when it is busy (to say why we wait)."""
    fh = try_lock(path)
    if fh is None:
        if on_wait is not None:
            on_wait()
        fh = _open_locked(path, wait=True)
    try:
        yield
    finally:
        fh.close()  # releases the lock
