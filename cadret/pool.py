"""A process pool (the generators, the index build's voxelisation) safe to start from a server process.

Workers are forked (cheap, no re-import) and reset SIGINT/SIGTERM to their defaults: a
fork of uvicorn (or any process with Python signal handlers) would otherwise inherit
handlers that swallow the pool's termination and hang its shutdown for ever. On a normal
exit the pool is closed and joined (workers leave by themselves); on an error it is
terminated. A module that another thread of the parent is still importing at the fork stays
locked in every worker for ever, so the modules the workers import lazily are named in
``preload`` and imported by the parent first (the import waits for the other thread's).
"""

from __future__ import annotations

import contextlib
import importlib
import multiprocessing as mp
import os
import signal
from collections.abc import Iterator


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # one BLAS/OpenMP thread per worker: the processes already use the cores
    os.environ["OMP_NUM_THREADS"] = "1"


@contextlib.contextmanager
def worker_pool(workers: int, preload: tuple[str, ...] = ()) -> Iterator[mp.pool.Pool]:
    """Yields a pool of ``workers`` processes, ``preload`` modules imported before the fork;
    closes and joins it on exit."""
    for name in preload:
        importlib.import_module(name)
    methods = mp.get_all_start_methods()
    ctx = mp.get_context("fork") if "fork" in methods else mp.get_context()
    pool = ctx.Pool(workers, initializer=_init_worker)
    try:
        yield pool
    except BaseException:
        pool.terminate()
        pool.join()
        raise
    pool.close()
    pool.join()
